"""``mocaplabel eval``: the thesis' protocol (chapter 5) on labelled trials with a model file."""

from __future__ import annotations

import json
from pathlib import Path

import click

from mocaplabel.errors import MocapError, NotFoundError

from . import main


@main.command("eval")
@click.argument("files", nargs=-1, required=True, type=click.Path(dir_okay=False))
@click.option("--model", "model_path", type=click.Path(dir_okay=False), required=True, help="Model file.")
@click.option("--occlusions", default=4, show_default=True, help="Markers hidden per frame.")
@click.option("--ghosts", default=2, show_default=True, help="Ghosts added per frame.")
@click.option("--near-fraction", default=0.5, show_default=True,
              help="Share of ghosts 40-200 mm from a real marker (the rest uniform in the body's box).")
@click.option("--frames", "n_frames", default=2000, show_default=True,
              help="Corrupted clouds per run (sampled with replacement); 0 = every frame once.")
@click.option("--step", default=1, show_default=True, help="Use every step-th frame of the trials.")
@click.option("--seed", default=0, show_default=True)
@click.option("--min-hit-rate", type=float, help="Rule: votes only from solvers with this hit rate.")
@click.option("--min-confidence", type=float, help="Rule: assign only with this confidence.")
@click.option("--full-check/--no-full-check", default=None, help="Rule: full-solver check of the result.")
@click.option("--occlusion-search/--no-occlusion-search", default=None,
              help="Rule: occlusion-tolerant full-solver search instead of the labelling matrix.")
@click.option("--occlusion-ratio", type=float, help="Occlusion search: typicality ratio (0 = safe rule).")
@click.option("--min-margin", type=float, help="Occlusion search: minimum margin inside each interval.")
@click.option("--max-deviation", type=float,
              help="Occlusion search: turn on the per-marker verification at this deviation threshold "
              "(the model needs a fitted verifier; see mocaplabel.verify).")
@click.option("--adapt-subject", is_flag=True,
              help="Occlusion search: measure subject adaptation (mocaplabel.subject) per trial: every frame "
              "of each trial corrupted once and labelled together (--frames is not used).")
@click.option("--grid", is_flag=True, help="Add the target x occlusions 1..5 grid (Tables 5.4, 5.5).")
@click.option("--grid-occlusions", default="1..5", show_default=True,
              help="Occlusion counts of the grid rows: a range or a list (0 shows what the targets cost a "
              "model that only labels complete frames).")
@click.option("--plot", "plot_path", type=click.Path(dir_okay=False), help="FA vs FO PNG (implies --grid).")
@click.option("--json", "json_path", type=click.Path(dir_okay=False), help="Write the full report as JSON.")
def evaluate_cmd(files: tuple[str, ...], model_path: str, occlusions: int, ghosts: int,
                 near_fraction: float, n_frames: int, step: int, seed: int, min_hit_rate: float | None,
                 min_confidence: float | None, full_check: bool | None, occlusion_search: bool | None,
                 occlusion_ratio: float | None, min_margin: float | None, max_deviation: float | None,
                 adapt_subject: bool, grid: bool, grid_occlusions: str,
                 plot_path: str | None, json_path: str | None) -> None:
    """Measure FA/FO of a model on labelled C3D/TRC FILES: shuffle, hide, add ghosts, label, compare."""
    from mocaplabel import model_io
    from mocaplabel.evaluation import evaluate, evaluate_subject, grid_tables, marker_table, plot_fa_fo
    from mocaplabel.io import read_trial
    from mocaplabel.labelling import Labeller, LabellingOptions

    from .capturability import occlusion_counts

    rows = occlusion_counts(grid_occlusions)
    for f in files:
        if not Path(f).is_file():
            raise NotFoundError(f"no such file: {f}")
    model = model_io.load(model_path)
    changes = {k: v for k, v in (("min_hit_rate", min_hit_rate), ("min_confidence", min_confidence),
                                 ("full_check", full_check), ("occlusion_search", occlusion_search),
                                 ("occlusion_ratio", occlusion_ratio), ("min_margin", min_margin))
               if v is not None}
    if max_deviation is not None:
        changes.update(verify_markers=True, max_deviation=max_deviation)
    if adapt_subject and (grid or plot_path):
        raise MocapError("--adapt-subject measures whole trials; --grid/--plot sample frames across "
                         "trials: run them separately")
    # checked here, once, as every labelling entry point checks its options: the Labeller refuses a bad
    # value (a NaN threshold would silently do nothing) or a rule the model cannot honour
    options = LabellingOptions(rules=changes, adapt_subject=adapt_subject or None)
    Labeller(model, options)
    trials = [read_trial(f) for f in files]
    for t in trials:
        model.marker_model.extract(t)  # fail early, naming the file, when a marker cannot be found
    if adapt_subject:
        report = evaluate_subject(model, trials, occlusions=occlusions, ghosts=ghosts,
                                  near_fraction=near_fraction, seed=seed, step=step, options=options)
    else:
        report = evaluate(model, trials, occlusions=occlusions, ghosts=ghosts, near_fraction=near_fraction,
                          n_frames=n_frames or None, seed=seed, step=step, options=options,
                          grid=grid or bool(plot_path), grid_occlusions=rows)
    r = report["rates"]
    click.echo(f"{report['frames']} clouds, {occlusions} occlusions + {ghosts} ghosts per frame, "
               f"rules {report['rules']}")
    click.echo(marker_table(report))
    click.echo(f"FA {r['fa']:.4%}  FO {r['fo']:.2%}  missed {r['missed']:.2%}  "
               f"precision {r['precision']:.5f}  recall {r['recall']:.4f}  F1 {r['f1']:.4f}")
    if "grid" in report:
        click.echo(grid_tables(report))
    if plot_path:
        plot_fa_fo(report, plot_path)
        click.echo(f"wrote {plot_path}")
    if json_path:
        Path(json_path).write_text(json.dumps(report, indent=1))
        click.echo(f"wrote {json_path}")
