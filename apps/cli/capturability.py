"""``mocaplabel capturability``: which markers of a marker model a trained model can label (thesis §6.1)."""

from __future__ import annotations

import json
from pathlib import Path

import click

from mocaplabel.errors import MocapError, NotFoundError

from . import main


def occlusion_counts(text: str) -> tuple[int, ...]:
    try:
        lo, _, hi = text.partition("..")
        out = tuple(range(int(lo), int(hi) + 1)) if hi else tuple(int(x) for x in text.split(","))
    except ValueError:
        raise MocapError(f"--occlusions wants a range like 0..5 or a list like 0,2,4, not {text!r}") from None
    if not out or min(out) < 0:
        raise MocapError(f"--occlusions wants counts >= 0, not {text!r}")
    return out


@main.command("capturability")
@click.argument("model_path", type=click.Path(dir_okay=False))
@click.argument("files", nargs=-1, required=True, type=click.Path(dir_okay=False))
@click.option("-o", "--output", "json_path", type=click.Path(dir_okay=False), help="Report JSON to write.")
@click.option("--plot", "plot_path", type=click.Path(dir_okay=False), help="Write the hit-rate plot as PNG.")
@click.option("--occlusions", default="0..5", show_default=True, help="Occlusion counts: a range or a list.")
@click.option("--ghosts", default=2, show_default=True, type=click.IntRange(min=0),
              help="Ghosts added per frame.")
@click.option("--frames", "n_frames", default=1000, show_default=True, type=click.IntRange(min=0),
              help="Corrupted clouds per occlusion count (sampled with replacement); 0 = every frame once.")
@click.option("--step", default=1, show_default=True, type=click.IntRange(min=1),
              help="Use every step-th frame of the trials.")
@click.option("--seed", default=0, show_default=True)
@click.option("--min-assigned", default=20, show_default=True, type=click.IntRange(min=1),
              help="A solver's hit rate counts only when it assigned the marker this often.")
@click.option("--target", default=0.99, show_default=True, type=click.FloatRange(0, 1),
              help="Hit rate a supported marker keeps.")
def capturability_cmd(model_path: str, files: tuple[str, ...], json_path: str | None, plot_path: str | None,
                      occlusions: str, ghosts: int, n_frames: int, step: int, seed: int, min_assigned: int,
                      target: float) -> None:
    """Per marker of MODEL_PATH's marker model: the best hit rate its solvers reach on labelled FILES, and
    how it falls with 0..5 occlusions (+ ghosts)."""
    from mocaplabel import model_io
    from mocaplabel.capturability import capturability, table
    from mocaplabel.io import read_trial

    counts = occlusion_counts(occlusions)
    for f in (model_path, *files):
        if not Path(f).is_file():
            raise NotFoundError(f"no such file: {f}")
    for target_path in (json_path, plot_path):
        if target_path and not Path(target_path).resolve().parent.is_dir():
            raise MocapError(f"cannot write {target_path}: its folder does not exist")
    model = model_io.load(model_path)
    trials = [read_trial(f) for f in files]
    for t in trials:
        model.marker_model.extract(t)  # fail early, naming the file, when a marker cannot be found
    report = capturability(model, trials, occlusions=counts, ghosts=ghosts, n_frames=n_frames or None,
                           seed=seed, step=step, min_assigned=min_assigned, target=target)
    report["files"] = [Path(f).name for f in files]
    click.echo(f"{report['source_frames']} labelled frames, {report['rows'][0]['frames']} clouds per "
               f"occlusion count, {ghosts} ghosts; best hit rate (its coverage of present markers):")
    click.echo(table(report))
    if json_path:
        Path(json_path).write_text(json.dumps(report, indent=1))
        click.echo(f"wrote {json_path}")
    if plot_path:
        plot(report, plot_path)
        click.echo(f"wrote {plot_path}")


def plot(report: dict, path: str) -> None:
    """Two panels over occlusions: each marker's best hit rate, and the coverage of that solver."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    occ = report["occlusions"]
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(10, 4.5), dpi=110)
    colours = plt.get_cmap("tab20")
    for j, name in enumerate(report["markers"]):
        rates = [r["markers"][j]["best_hit_rate"] for r in report["rows"]]
        cover = [r["markers"][j]["coverage"] for r in report["rows"]]
        style = {"color": colours(j % 20), "marker": "o", "ms": 3, "lw": 1.2, "label": name}
        ax1.plot(occ, [float("nan") if r is None else 100 * r for r in rates], **style)
        ax2.plot(occ, [100 * c for c in cover], **style)
    ax1.axhline(100 * report["target"], color="grey", ls="--", lw=0.8)
    shown = [100 * m["best_hit_rate"] for r in report["rows"] for m in r["markers"] if m["best_hit_rate"]]
    ax1.set_ylim(max(0.0, 5 * (min(shown, default=0.0) // 5) - 5), 100.5)  # low rates would squash the rest
    ax1.set_ylabel("best hit rate of one solver or the labeller (%)")
    ax2.set_ylabel("frames it answers (% of present)")
    for ax in (ax1, ax2):
        ax.set_xlabel(f"occlusions per frame (+ {report['ghosts']} ghosts)")
        ax.set_xticks(occ)
        ax.grid(alpha=0.3)
    ax2.legend(fontsize=7, ncol=2, loc="upper right")
    fig.suptitle(f"Capturability of {report['marker_model']} ({report['solvers']} solver(s); missing points: "
                 f"no solver answered {report['min_assigned']}+ times)", fontsize=9)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
