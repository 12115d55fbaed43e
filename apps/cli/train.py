"""``mocaplabel train``: fit a model on labelled trials and write a model file."""

from __future__ import annotations

from pathlib import Path

import click
from tqdm import tqdm

from mocaplabel.errors import MocapError, NotFoundError

from . import main


@main.command()
@click.argument("files", nargs=-1, required=True, type=click.Path(dir_okay=False))
@click.option("--motion", default="gait", show_default=True, help="Motion type the model is for.")
@click.option("--markers", "marker_model", default="helen-hayes-15", show_default=True,
              help="Built-in marker model name, a marker-model JSON file, or 'auto': the physical markers "
                   "every training trial carries.")
@click.option("-o", "--output", type=click.Path(dir_okay=False), help="Also write a stand-alone model file.")
@click.option("--register/--no-register", default=None,
              help="Register the model as the next version of MOTION in the store (default: yes unless -o).")
@click.option("--store", "store_url", envvar="MOCAPLABEL_DATABASE_URL", help="Model store URL.")
@click.option("--fast", is_flag=True, help="Small settings (tests, trials): seconds instead of minutes; "
              "a full-solver-only model unless --occlusion-search is given.")
@click.option("--seed", default=0, show_default=True)
@click.option("--occlusion-search/--no-occlusion-search", default=None,
              help="Label occluded frames with the occlusion-tolerant full-solver search (pair classifiers, "
                   "occlusion mining, and from 2+ subjects the subject prior): the default, except with "
                   "--fast.")
def train(files: tuple[str, ...], motion: str, marker_model: str, output: str | None, register: bool | None,
          store_url: str | None, fast: bool, seed: int, occlusion_search: bool | None) -> None:
    """Train a labelling model on labelled C3D/TRC FILES; register it in the store and/or write it."""
    from mocaplabel import model_io
    from mocaplabel.io import read_trial
    from mocaplabel.markers import load_marker_model
    from mocaplabel.training import TrainConfig
    from mocaplabel.training import train as fit

    mm = None if marker_model == "auto" else load_marker_model(marker_model)  # an unknown one fails first
    if output and not Path(output).resolve().parent.is_dir():
        raise MocapError(f"cannot write {output}: its folder does not exist")
    for f in files:
        if not Path(f).is_file():
            raise NotFoundError(f"no such file: {f}")
    trials = [read_trial(f) for f in tqdm(files, desc="reading", unit="trial", leave=False)]
    if mm is None:
        from mocaplabel.markers.auto import auto_marker_model

        mm = auto_marker_model(trials)
        click.echo(f"marker model {mm.name}: {' '.join(mm.markers)}")
    for t in trials:
        mm.extract(t)  # fail early, naming the file, when a marker cannot be found
    config = TrainConfig.fast(seed=seed) if fast else TrainConfig(seed=seed)
    if occlusion_search is not None:
        import dataclasses

        config = dataclasses.replace(config, occlusion_search=occlusion_search)
    with tqdm(total=100, desc="training", unit="%", bar_format="{l_bar}{bar}| {postfix}") as bar:
        def progress(frac: float, msg: str) -> None:
            bar.n = round(100 * frac)
            bar.set_postfix_str(msg[:60])
            bar.refresh()

        model = fit(trials, mm, config, progress, motion=motion)
    what = _describe(model, len(trials))
    if output:
        model_io.save(model, output)
        click.echo(f"wrote {output}: {what}")
    if register if register is not None else not output:
        from .models import register_in_store

        version = register_in_store(model, motion=motion, marker_model=mm.name, files=list(files),
                                    params={"fast": fast, "seed": seed,
                                            "occlusion_search": config.occlusion_search},
                                    store_url=store_url)
        click.echo(f"registered {motion} version {version.version} in the store "
                   f"(promote it with 'mocaplabel models promote {motion} {version.version}'): {what}")


def _describe(model, n_trials: int) -> str:
    """One line on what was trained; a model by body part names each part's markers and classifiers."""
    if model.parts:
        parts = ", ".join(f"{p.marker_model.name.rsplit('.', 1)[-1]} ({p.marker_model.n} markers, "
                          f"{len(p.solvers[0].kinds_)} weak classifiers)" for p in model.parts)
        return f"{len(model.parts)} body parts: {parts}, {n_trials} trial(s)"
    full = model.solvers[0]
    return (f"{len(full.kinds_)} weak classifiers from a pool of {full.pool_size_}, "
            f"{len(model.solvers)} solver(s), {n_trials} trial(s)")
