"""``mocaplabel label``: label an anonymous C3D/TRC with a model file and write the labelled C3D."""

from __future__ import annotations

import json
from pathlib import Path

import click
from tqdm import tqdm

from mocaplabel.errors import MocapError

from . import main


@main.command()
@click.argument("input_file", type=click.Path(dir_okay=False))
@click.option("--model", "model_path", type=click.Path(dir_okay=False), help="Model file.")
@click.option("--motion", help="Use this motion's model from the store instead of a file.")
@click.option("--version", "version_ref", default="production", show_default=True,
              help="With --motion: a version number or alias.")
@click.option("--markers", "marker_model", help="With --motion: the model for this marker model "
              "(e.g. plug-in-gait-39, helen-hayes-15); default: the motion's production model.")
@click.option("--store", "store_url", envvar="MOCAPLABEL_DATABASE_URL", help="Model store URL.")
@click.option("-o", "--output", type=click.Path(dir_okay=False), required=True, help="Labelled C3D to write.")
@click.option("--json", "json_path", type=click.Path(dir_okay=False), help="Also write assignments as JSON.")
@click.option("--calibration", type=click.Path(dir_okay=False),
              help="INPUT_FILE holds 2D blob frames (.json/.npz); triangulate with this calibration first.")
@click.option("--vertical-axis", type=click.Choice(["x", "y", "z"]), default="z", show_default=True,
              help="With --calibration: the world axis that points up.")
@click.option("--adapt-subject/--no-adapt-subject", default=None,
              help="Verify every frame's labels against the trial's own person, estimated from its "
              "labelled frames (an occlusion model with a subject prior; default: the model's rules).")
@click.option("--temporal", is_flag=True,
              help="Consolidate over time (§6.2): withdraw per-frame labels continuity contradicts, then "
              "fill gaps from tracklets' agreeing labels and from each marker's own trajectory.")
@click.option("--tracklets", type=click.Choice(["auto", "channels", "nearest"]), default="auto",
              show_default=True, help="With --temporal: input channels as trajectories, nearest-neighbour "
              "chains, or channels when they are continuous in time.")
@click.option("--gate", type=click.FloatRange(min=0, min_open=True),
              help="With --temporal: tracklet gate in mm (default: 20 mm at 300 Hz, scaled by the rate).")
def label(input_file: str, model_path: str | None, motion: str | None, version_ref: str,
          marker_model: str | None, store_url: str | None, output: str, json_path: str | None,
          calibration: str | None,
          vertical_axis: str, adapt_subject: bool | None, temporal: bool, tracklets: str,
          gate: float | None) -> None:
    """Label INPUT_FILE (C3D or TRC, or 2D frames with --calibration): its points are anonymous candidates."""
    from mocaplabel import model_io
    from mocaplabel.pipeline import label_2d_file, label_file

    if marker_model and not motion:
        raise MocapError("--markers picks a model of the store: give it with --motion MOTION")
    if not model_path and not motion:
        raise MocapError("no model given: pass --model FILE or --motion MOTION (its production version)")
    if not Path(input_file).is_file():
        raise MocapError(f"no such file: {input_file}")
    for target in (output, json_path):
        if target and not Path(target).resolve().parent.is_dir():
            raise MocapError(f"cannot write {target}: its folder does not exist")
    if model_path:
        model = model_io.load(model_path)
    else:
        from .models import load_from_store

        _version, model = load_from_store(motion, version_ref, store_url, marker_model)
    if adapt_subject and (not model.rules.occlusion_search or model.subject_prior is None):
        raise MocapError("--adapt-subject needs an occlusion-search model with a subject prior "
                         "(mocaplabel train --occlusion-search, from 2 or more subjects)")
    with tqdm(total=100, desc="labelling", unit="%") as bar:
        def progress(frac: float, _msg: str) -> None:
            bar.n = round(100 * frac)
            bar.refresh()

        opts = {"temporal": temporal, "tracklets": tracklets, "gate": gate, "adapt_subject": adapt_subject}
        if calibration:
            up = "xyz".index(vertical_axis)
            labels = label_2d_file(input_file, calibration, output, model, up, progress, **opts)
        else:
            labels = label_file(input_file, output, model, progress, **opts)
    if json_path:
        # per frame, per model marker: the input channel given to it (-1 = none) and its confidence;
        # with --temporal, 1 where that label came from temporal consolidation, and 1 where the frame's
        # own label was withdrawn because continuity contradicts it
        doc = {**labels.summary(), "assignment": labels.assignment.tolist(),
               "confidence": [[round(float(c), 4) for c in row] for row in labels.confidence]}
        if labels.temporal is not None:
            doc["temporal_filled"] = labels.temporal.astype(int).tolist()
        if labels.removed is not None:
            doc["temporal_removed"] = labels.removed.astype(int).tolist()
        Path(json_path).write_text(json.dumps(doc))
    cov = labels.coverage
    extra = ""
    if labels.temporal is not None:
        extra = f" ({int(labels.temporal.sum())} labels filled from {labels.tracklets} tracklets"
        extra += f", {int(labels.removed.sum())} withdrawn)" if labels.removed is not None else ")"
    if labels.subject is not None:
        frames = labels.subject["frames"]
        extra += (f"; adapted to the subject from {frames} frames" if frames
                  else "; too few labelled frames to adapt to the subject")
    click.echo(f"wrote {output}: {labels.assignment.shape[0]} frames, mean marker coverage {cov.mean():.1%}"
               + extra)
    for sentence in labels.explanation:  # why coverage is low (mocaplabel.coverage)
        click.echo(f"  why: {sentence}")
