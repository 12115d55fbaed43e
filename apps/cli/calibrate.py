"""``mocaplabel calibrate``: a candidate model for one lab from the shared model and 1-3 of its trials."""

from __future__ import annotations

import os
from pathlib import Path

import click

from mocaplabel.errors import MocapError, TrainingDataError

from . import main

MAX_LAB_TRIALS = 3


@main.command()
@click.argument("files", nargs=-1, required=True, type=click.Path(dir_okay=False))
@click.option("--motion", default="gait", show_default=True, help="Motion type the model is for.")
@click.option("--markers", "marker_model", default="helen-hayes-15", show_default=True,
              help="Built-in marker model name or a marker-model JSON file.")
@click.option("--model", "base_path", required=True, type=click.Path(dir_okay=False),
              help="The shared model to calibrate (a model file).")
@click.option("--data", "data_dir", type=click.Path(file_okay=False),
              help="Folder holding the shared model's training trials "
                   "[MOCAPLABEL_DATA, else ../shared/data].")
@click.option("-o", "--output", type=click.Path(dir_okay=False), help="Write the candidate model here.")
@click.option("--register/--no-register", default=None,
              help="Register the candidate as the next version of MOTION (default: yes unless -o); it is "
                   "not promoted: promotion goes through the evaluation gate.")
@click.option("--store", "store_url", envvar="MOCAPLABEL_DATABASE_URL", help="Model store URL.")
@click.option("--variants", default=2, show_default=True, help="Synthetic people per real subject.")
@click.option("--fast", is_flag=True, help="Small training settings (tests): seconds, not minutes.")
@click.option("--check", is_flag=True,
              help="Only report how well the shared model fits the lab's placement (no training): per "
                   "placement quantity, the share of the FILES' frames outside the model's training ranges.")
def calibrate(files: tuple[str, ...], motion: str, marker_model: str, base_path: str, data_dir: str | None,
              output: str | None, register: bool | None, store_url: str | None, variants: int,
              fast: bool, check: bool) -> None:
    """Build a candidate model for a lab from the shared model plus 1-3 of the lab's labelled or verified
    trials FILES: retrained on the shared trials and FILES, the variation narrowed to the lab's placement."""
    import dataclasses

    import numpy as np

    from mocaplabel import model_io
    from mocaplabel.io import read_trial
    from mocaplabel.lab_calibration import (
        base_config,
        fit_report,
        fit_summary,
        model_ranges,
        shared_trial_paths,
    )
    from mocaplabel.lab_calibration import calibrate as build
    from mocaplabel.markers import load_marker_model
    from mocaplabel.placement import ANGLES
    from mocaplabel.training import TrainConfig

    if len(files) > MAX_LAB_TRIALS:
        raise MocapError(f"{len(files)} lab trials given; a calibration takes 1 to {MAX_LAB_TRIALS} "
                         "(train a lab model with 'mocaplabel train' for more)")
    for f in (*files, base_path):
        if not Path(f).is_file():
            raise MocapError(f"no such file: {f}")
    if output and not Path(output).resolve().parent.is_dir():
        raise MocapError(f"cannot write {output}: its folder does not exist")
    mm = load_marker_model(marker_model)
    base = model_io.load(base_path)
    root = Path(data_dir or os.environ.get("MOCAPLABEL_DATA") or Path.cwd().parent / "shared" / "data")
    try:
        shared_paths = shared_trial_paths(base, root)
    except TrainingDataError as exc:
        raise MocapError(f"{exc} under {root}; point --data at the shared data folder") from None
    lab = [read_trial(f) for f in files]
    for t in lab:
        mm.extract(t)  # fail early, naming the file, when a marker cannot be found
    shared = [read_trial(p) for p in shared_paths]
    if check:
        ranges = model_ranges(base, shared, mm)
        fit = fit_report(ranges, lab, mm)
        click.echo(f"lab fit ({len(lab)} trial(s), {fit['frames']} frames): {fit_summary(fit)}")
        for q, share in fit["outside"].items():
            lo, hi = np.degrees(ranges[q]) if q in ANGLES else ranges[q]
            unit = "°" if q in ANGLES else " mm"
            click.echo(f"  {q.replace('_', ' '):<18} {fit['markers'][q]:<14} {share:6.1%} of frames outside "
                       f"{lo:.0f}{unit} to {hi:.0f}{unit}")
        return
    config = base_config(base)
    if fast:
        config = dataclasses.replace(TrainConfig.fast(), occlusion_search=config.occlusion_search)
    model = build(base, shared, lab, mm, variants=variants, config=config, motion=motion)
    what = (f"{len(shared)} shared + {len(lab)} lab trial(s), {model.meta['training']['frames']} frames, "
            f"{model.meta['training']['seconds']} s")
    click.echo(f"lab fit before calibrating ({len(lab)} trial(s)): "
               f"{fit_summary(model.meta['lab_calibration']['fit_before'])}")
    if output:
        model_io.save(model, output)
        click.echo(f"wrote candidate {output}: {what}")
    if register if register is not None else not output:
        from .models import register_in_store

        version = register_in_store(model, motion=motion, marker_model=mm.name,
                                    files=[*map(str, shared_paths), *files],
                                    params={"lab_calibration": True, "variants": variants, "fast": fast},
                                    store_url=store_url)
        click.echo(f"registered candidate {motion} version {version.version} (not promoted): {what}")
