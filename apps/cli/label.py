"""``mocaplabel label``: label an anonymous C3D/TRC with a model file and write the labelled C3D or TRC;
several files or a folder go through :mod:`apps.cli.batch` (one output each, and a summary table)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import TYPE_CHECKING

import click
from tqdm import tqdm

from mocaplabel.errors import MocapError, NotFoundError
from mocaplabel.io import OUTPUT_FORMATS, output_format

from . import batch, main
from .batch import ModelUsed

if TYPE_CHECKING:
    from mocaplabel.labelling import Labeller, LabellingOptions
    from mocaplabel.trial import Trial


@main.command()
@click.argument("inputs", nargs=-1, required=True, type=click.Path())
@click.option("--model", "model_path", type=click.Path(dir_okay=False), help="Model file.")
@click.option("--motion", help="Use this motion's model from the store instead of a file.")
@click.option("--version", "version_ref",
              help="With --motion: a version number or alias [default: production, or the motion's "
              "full-body model for a whole capture far larger than production's marker model].")
@click.option("--markers", "marker_model", help="With --motion: the model for this marker model "
              "(e.g. plug-in-gait-39, helen-hayes-15); default: production's, unless the capture holds "
              "far more points than it knows and a larger built-in marker model fits (as an upload).")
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
def label(inputs: tuple[str, ...], model_path: str | None, motion: str | None, version_ref: str | None,
          marker_model: str | None, store_url: str | None, output: str, fmt: str | None,
          json_path: str | None, calibration: str | None,
          vertical_axis: str, adapt_subject: bool | None, temporal: bool, tracklets: str,
          gate: float | None) -> None:
    """Label INPUTS (C3D or TRC files or folders of them, or 2D frames with --calibration): their points are
    anonymous candidates."""
    from mocaplabel.io import read_trial
    from mocaplabel.labelling import LabellingOptions
    from mocaplabel.pipeline import label_2d_file, label_file

    if marker_model and not motion:
        raise MocapError("--markers picks a model of the store: give it with --motion MOTION")
    if not model_path and not motion:
        raise MocapError("no model given: pass --model FILE or --motion MOTION (its production version)")
    pairs = None
    if batch.is_batch(inputs, output):
        if json_path or calibration:
            raise MocapError("--json and --calibration write one file: give one input and -o a file name "
                             "(not a folder), one trial at a time")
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
    options = LabellingOptions(adapt_subject=adapt_subject, temporal=temporal, tracklets=tracklets, gate=gate)
    models = Models(options, model_path, motion, version_ref, store_url, marker_model,
                    two_d=bool(calibration))
    if pairs is not None:
        def label_one(src: Path, out: Path):
            trial = read_trial(src)
            labeller, used = models.for_trial(trial)
            return label_file(src, out, labeller, trial=trial), trial, used

        batch.label_many(pairs, label_one)
        return
    with tqdm(total=100, desc="labelling", unit="%") as bar:
        def progress(frac: float, _msg: str) -> None:
            bar.n = round(100 * frac)
            bar.refresh()

        if calibration:
            up = "xyz".index(vertical_axis)
            labeller, used = models.for_trial(None)
            labels = label_2d_file(input_file, calibration, output, labeller, up, progress)
        else:
            labeller, used = models.for_trial(trial)
            labels = label_file(input_file, output, labeller, progress, trial=trial)
    if json_path:
        doc = {**labels.to_json(), "marker_model": used.marker_model, "marker_model_why": used.why}
        if used.chosen:  # the upload's key for the same sentence (the REST job result and report)
            doc["marker_model_choice"] = used.why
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
    click.echo(f"  marker model {used.marker_model}: {used.why}")
    for sentence in labels.explanation:  # why coverage is low (mocaplabel.coverage)
        click.echo(f"  why: {sentence}")


class Models:
    """The Labeller for each trial and which marker model it is, with why in words. A model file or an
    explicit ``--markers``/``--version`` labels every trial; otherwise the store's
    ``ModelRegistry.for_capture`` (the rule REST uploads get) picks per trial, each version loaded once."""

    def __init__(self, options: LabellingOptions, model_path: str | None, motion: str | None,
                 ref: str | None, store_url: str | None, marker_model: str | None,
                 two_d: bool = False) -> None:
        from mocaplabel import model_io
        from mocaplabel.labelling import Labeller

        self.options, self.motion = options, motion
        self._labellers: dict[int, Labeller] = {}
        self._fixed: tuple[Labeller, ModelUsed] | None = None
        if model_path:
            model = model_io.load(model_path)
            self._fixed = (Labeller(model, options),
                           ModelUsed(model.marker_model.name, f"the model file {Path(model_path).name}"))
            return
        from .models import open_cli_store

        self.store = open_cli_store(store_url)
        if marker_model or ref or two_d:
            mv, model = self.store.models.load(motion, ref or "production", marker_model)
            asked = (f"asked for with --markers {marker_model}" if marker_model
                     else f"{motion} version {mv.version}, asked for with --version {ref}" if ref
                     # 2D frames are triangulated inside label_2d_file, after the model is chosen
                     else f"the production model of {motion} (version {mv.version}; 2D input)")
            self._fixed = (Labeller(model, options), ModelUsed(mv.marker_model, asked))
        else:
            self.store.models.resolve(motion, "production")  # an unknown motion fails before any labelling

    def for_trial(self, trial: Trial | None) -> tuple[Labeller, ModelUsed]:
        """(Labeller, model used) for ``trial`` (None: a 2D input, which always has a fixed model)."""
        if self._fixed is not None:
            return self._fixed
        assert trial is not None and self.motion is not None
        from mocaplabel.labelling import Labeller

        mv, why = self.store.models.for_capture(self.motion, trial)
        if mv.version not in self._labellers:
            _mv, model = self.store.models.load(self.motion, mv.version)
            self._labellers[mv.version] = Labeller(model, self.options)
        why_not = f"the production model of {self.motion} (version {mv.version})"
        used = ModelUsed(mv.marker_model, why or why_not, chosen=why is not None)
        return self._labellers[mv.version], used
