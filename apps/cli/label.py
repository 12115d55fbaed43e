"""``mocaplabel label``: label an anonymous C3D/TRC with a model file and write the labelled C3D or TRC;
several files or a folder go through :mod:`apps.cli.batch` (one output each, and a summary table)."""

from __future__ import annotations

import json
from pathlib import Path

import click
from tqdm import tqdm

from mocaplabel.errors import MocapError, NotFoundError
from mocaplabel.io import OUTPUT_FORMATS, output_format, read_trial

from . import batch, main


@main.command()
@click.argument("inputs", nargs=-1, required=True, type=click.Path())
@click.option("--model", "model_path", type=click.Path(dir_okay=False), help="Model file.")
@click.option("--motion", help="Use this motion's model from the store instead of a file.")
@click.option("--version", "version_ref", default="production", show_default=True,
              help="With --motion: a version number or alias.")
@click.option("--markers", "marker_model", help="With --motion: the model for this marker model "
              "(e.g. plug-in-gait-39, helen-hayes-15); default: the motion's production model.")
@click.option("--store", "store_url", envvar="MOCAPLABEL_DATABASE_URL", help="Model store URL.")
@click.option("-o", "--output", type=click.Path(), required=True,
              help="Labelled file to write (.trc: TRC for OpenSim, else C3D); with several inputs or a "
              "folder, the folder to write them into (created), with summary.csv.")
@click.option("--format", "fmt", type=click.Choice(OUTPUT_FORMATS),
              help="Output format [default: from -o's suffix; c3d for a folder].")
@click.option("--json", "json_path", type=click.Path(dir_okay=False), help="Also write assignments as JSON.")
@click.option("--calibration", type=click.Path(dir_okay=False),
              help="The input holds 2D blob frames (.json/.npz); triangulate with this calibration first.")
@click.option("--vertical-axis", type=click.Choice(["x", "y", "z"]), default="z", show_default=True,
              help="With --calibration: the world axis that points up.")
@click.option("--adapt-subject/--no-adapt-subject", default=None,
              help="Verify every frame's labels against the trial's own person, estimated from its "
              "labelled frames (an occlusion model with a subject prior; default: on whenever the model "
              "can adapt).")
@click.option("--temporal", is_flag=True,
              help="Consolidate over time (§6.2): withdraw per-frame labels continuity contradicts, then "
              "fill gaps from tracklets' agreeing labels and from each marker's own trajectory.")
@click.option("--tracklets", type=click.Choice(["auto", "channels", "nearest"]), default="auto",
              show_default=True, help="With --temporal: input channels as trajectories, nearest-neighbour "
              "chains, or channels when they are continuous in time.")
@click.option("--gate", type=click.FloatRange(min=0, min_open=True),
              help="With --temporal: tracklet gate in mm (default: 20 mm at 300 Hz, scaled by the rate).")
def label(inputs: tuple[str, ...], model_path: str | None, motion: str | None, version_ref: str,
          marker_model: str | None, store_url: str | None, output: str, fmt: str | None,
          json_path: str | None, calibration: str | None,
          vertical_axis: str, adapt_subject: bool | None, temporal: bool, tracklets: str,
          gate: float | None) -> None:
    """Label INPUTS (C3D or TRC files or folders of them, or 2D frames with --calibration): their points are
    anonymous candidates."""
    from mocaplabel import model_io
    from mocaplabel.labelling import Labeller, LabellingOptions
    from mocaplabel.pipeline import label_2d_file, label_file

    if marker_model and not motion:
        raise MocapError("--markers picks a model of the store: give it with --motion MOTION")
    if not model_path and not motion:
        raise MocapError("no model given: pass --model FILE or --motion MOTION (its production version)")
    pairs = None
    if batch.is_batch(inputs, output):
        if json_path or calibration:
            raise MocapError("--json and --calibration take one input file; label those one at a time")
        pairs = batch.plan(inputs, output, fmt)
    input_file = inputs[0]
    if pairs is None and fmt and output_format(output) != fmt:
        raise MocapError(f"-o {output} does not end in .{fmt}, which --format {fmt} asks for")
    if pairs is None and not Path(input_file).is_file():
        raise NotFoundError(f"no such file: {input_file}")
    for target in (output, json_path):
        if target and not Path(target).resolve().parent.is_dir():
            raise MocapError(f"cannot write {target}: its folder does not exist")
    # read before the model loads and the progress bar starts: an unreadable input fails at once, on one
    # line of stderr (a fresh store would otherwise install the shipped models first)
    trial = None if pairs is not None or calibration else read_trial(input_file)
    if model_path:
        model = model_io.load(model_path)
    else:
        from .models import load_from_store

        _version, model = load_from_store(motion, version_ref, store_url, marker_model)
    labeller = Labeller(model, LabellingOptions(adapt_subject=adapt_subject, temporal=temporal,
                                                tracklets=tracklets, gate=gate))
    if pairs is not None:
        batch.label_many(pairs, lambda src, out: label_file(src, out, labeller))
        return
    with tqdm(total=100, desc="labelling", unit="%") as bar:
        def progress(frac: float, _msg: str) -> None:
            bar.n = round(100 * frac)
            bar.refresh()

        if calibration:
            up = "xyz".index(vertical_axis)
            labels = label_2d_file(input_file, calibration, output, labeller, up, progress)
        else:
            labels = label_file(input_file, output, labeller, progress, trial)
    if json_path:
        Path(json_path).write_text(json.dumps(labels.to_json()))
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
