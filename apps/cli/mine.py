"""``mocaplabel mine``: genetic search for partial solvers (thesis §4.5.3), resumable from its checkpoint."""

from __future__ import annotations

import json
from pathlib import Path

import click

from mocaplabel.errors import MocapError, NotFoundError

from . import main


@main.command()
@click.argument("files", nargs=-1, required=True, type=click.Path(dir_okay=False))
@click.option("--held-subject", "held", multiple=True, required=True,
              help="Subject id whose frames measure hit rates (repeat); never used to fit a candidate.")
@click.option("--markers", "marker_model", default="helen-hayes-15", show_default=True)
@click.option("--target", default=0.99, show_default=True, help="Target hit rate.")
@click.option("--evaluations", default=100, show_default=True, help="Budget of new candidates.")
@click.option("--seconds", type=float, help="Wall-time budget (not reproducible, unlike --evaluations).")
@click.option("--population", default=16, show_default=True)
@click.option("--occlusions", default=4, show_default=True)
@click.option("--ghosts", default=2, show_default=True)
@click.option("--seed", default=0, show_default=True)
@click.option("--checkpoint", type=click.Path(dir_okay=False), required=True,
              help="JSON checkpoint written every generation; an existing one is resumed.")
@click.option("-o", "--output", type=click.Path(dir_okay=False), required=True,
              help="Write every evaluated candidate and the ensemble as JSON.")
def mine(files: tuple[str, ...], held: tuple[str, ...], marker_model: str, target: float, evaluations: int,
         seconds: float | None, population: int, occlusions: int, ghosts: int, seed: int, checkpoint: str,
         output: str) -> None:
    """Mine partial solvers on labelled C3D/TRC FILES (fit on the other subjects, measure on --held)."""
    from mocaplabel.mining import GeneticSearch, MiningData, MiningSettings, local_evaluator

    for f in files:
        if not Path(f).is_file():
            raise NotFoundError(f"no such file: {f}")
    spec = {"files": [str(Path(f).resolve()) for f in files], "marker_model": marker_model, "step": 4,
            "held_subjects": list(held)}
    try:
        data = MiningData.from_spec(spec)
    except ValueError as exc:
        raise MocapError(f"{exc} (held subjects: {', '.join(held)})") from None
    settings = MiningSettings(occlusions=occlusions, ghosts=ghosts, seed=seed)
    evaluate = local_evaluator(data, settings)

    def progress(_f: float, msg: str) -> None:
        click.echo(msg)

    if Path(checkpoint).exists():
        ga = GeneticSearch.resume(checkpoint, evaluate, progress=progress, max_evaluations=evaluations,
                                  max_seconds=seconds)
        click.echo(f"resuming at generation {ga.generation}")
    else:
        ga = GeneticSearch(data.n_model, target, evaluate, population=population, generations=10_000,
                           max_evaluations=evaluations, max_seconds=seconds, seed=seed, checkpoint=checkpoint,
                           progress=progress)
    ensemble = ga.run()
    target = float(ga.target.min())  # a resumed search keeps the target it was started with
    doc = {"spec": spec, "settings": settings.to_dict(), "target": ga.target.tolist(),
           "ensemble": [r.to_dict() for r in ensemble], "results": [r.to_dict() for r in ga.results.values()]}
    Path(output).write_text(json.dumps(doc, indent=1))
    click.echo(f"{len(ga.results)} candidates evaluated, {len(ensemble)} reach {target:g} on a marker; "
               f"wrote {output}")
