"""``mocaplabel label`` over a session: many files or folders in, one labelled file each, one table out.

A clinic labels a whole session at once and wants to see at a glance which trials need a look: the
table gives each trial's coverage and, where it is low, the likeliest reason, read from the input
itself (markers absent from the capture, extra points, too many points) and from the labels (which
markers the model left out). One bad file does not stop the session: its row says why, and the
command ends with exit code 2 after the others are written.
"""

from __future__ import annotations

import csv
import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import click
import numpy as np

from mocaplabel.errors import MocapError
from mocaplabel.io import OUTPUT_FORMATS
from mocaplabel.pipeline import TrialLabels
from mocaplabel.trial import MAX_CANDIDATES, Trial

TRIAL_SUFFIXES = (".c3d", ".trc")
LOW_COVERAGE = 0.9  # below this a trial's row says why
SUMMARY_NAME = "summary.csv"


@dataclass(frozen=True)
class Row:
    """One trial of the summary; ``error`` set when it could not be labelled."""

    source: Path
    output: Path
    frames: int = 0
    coverage: float = 0.0
    full_frames: float = 0.0
    mean_confidence: float | None = None
    why: str = ""
    error: str | None = None
    marker_model: str = ""
    model_why: str = ""  # why that marker model labelled it (ModelUsed.why)
    model_chosen: bool = False


@dataclass(frozen=True)
class ModelUsed:
    """Which marker model labelled a trial, and why, in a clinician's words (``label``'s summary line,
    ``--json`` and summary.csv)."""

    marker_model: str
    why: str
    chosen: bool = False  # picked from the capture itself (the store's for_capture), not asked for


def is_batch(inputs: Sequence[str], output: str) -> bool:
    """Several inputs, a folder, or an ``-o`` that is a folder or ends in a slash (``-o OUT/``, as the
    README writes it, names a folder even before it exists): the batch path, which writes into it."""
    return (len(inputs) > 1 or Path(inputs[0]).is_dir() or Path(output).is_dir()
            or output.endswith(("/", os.sep)))


def plan(inputs: Sequence[str], out_dir: str, fmt: str | None) -> list[tuple[Path, Path]]:
    """(input, output) per trial, in order; a folder contributes its C3D/TRC files (not its subfolders).

    Refused before any labelling starts: a missing input, a folder with no trial, two inputs that would
    write the same output, an output that would overwrite an input, an ``-o`` that is a file."""
    fmt = fmt or "c3d"
    if fmt not in OUTPUT_FORMATS:
        raise MocapError(f"unknown --format {fmt!r}; choose one of {', '.join(OUTPUT_FORMATS)}")
    sources: list[Path] = []
    for item in inputs:
        path = Path(item)
        if path.is_dir():
            found = sorted(p for p in path.iterdir() if p.is_file() and p.suffix.lower() in TRIAL_SUFFIXES)
            if not found:
                raise MocapError(f"no C3D or TRC files in folder {item}")
            sources.extend(found)
        elif path.is_file():
            sources.append(path)
        else:
            raise MocapError(f"no such file or folder: {item}")
    target = Path(out_dir)
    if target.exists() and not target.is_dir():
        raise MocapError(f"with several inputs -o names a folder, and {out_dir} is a file")
    asked_folder = out_dir.endswith(("/", os.sep))  # -o x.c3d/ is a folder, whatever its name
    if not target.exists() and target.suffix.lower() in TRIAL_SUFFIXES and not asked_folder:
        raise MocapError(f"with several inputs or a folder -o names a folder, and {out_dir} looks like a "
                         "file name; pass a folder, e.g. -o OUT/")
    if not target.resolve().parent.is_dir():
        raise MocapError(f"cannot write into {out_dir}: its parent folder does not exist")
    pairs = [(src, target / f"{src.stem}.{fmt}") for src in sources]
    seen: dict[Path, Path] = {}
    inputs_resolved = {src.resolve() for src in sources}
    for src, out in pairs:
        key = out.resolve()
        if key in inputs_resolved:
            raise MocapError(f"writing {out} would overwrite an input; choose another -o folder")
        if key in seen:
            raise MocapError(f"{seen[key]} and {src} would both be written to {out}; label them separately")
        seen[key] = src
    return pairs


def why_low(trial: Trial, labels: TrialLabels) -> str:
    """The likeliest reasons, most telling first, for a trial whose coverage is low ('' when it is not)."""
    from mocaplabel.markers.auto import computed_channels

    cov = labels.coverage
    if not len(cov) or cov.mean() >= LOW_COVERAGE:
        return ""
    n = len(labels.markers)
    # candidate points per frame: a processed export's computed channels (PELO...) are not candidates
    present = (np.isfinite(trial.points).all(axis=2) & ~computed_channels(trial.labels)).sum(axis=1)
    reasons: list[str] = []
    crowded = float((present > MAX_CANDIDATES).mean())
    if crowded > 0:
        reasons.append(f"{crowded:.0%} of frames hold over {MAX_CANDIDATES} points (not a body: skipped)")
    short = float((present < n).mean())
    if short > 0.05:
        reasons.append(f"{short:.0%} of frames hold fewer points than the model's {n} markers")
    surplus = int(np.median(present)) - n
    if surplus > 0:
        points = "point" if surplus == 1 else "points"
        reasons.append(f"{surplus} {points} beyond the model's markers in a typical frame (ghosts, others)")
    worst = np.argsort(cov)[:3]
    reasons.append("least covered " + ", ".join(f"{labels.markers[j]} {cov[j]:.0%}" for j in worst))
    return "; ".join(reasons)


def label_many(
    pairs: Sequence[tuple[Path, Path]],
    label_one: Callable[[Path, Path], tuple[TrialLabels, Trial, ModelUsed]],
    echo: Callable[[str], None] = click.echo,
) -> list[Row]:
    """Label each pair with ``label_one(input, output)`` → (labels, the trial read, the model used), print
    the table, write summary.csv beside the outputs; raise MocapError at the end when any trial failed."""
    rows: list[Row] = []
    out_dir = pairs[0][1].parent
    out_dir.mkdir(exist_ok=True)
    with click.progressbar(pairs, label="labelling trials", file=click.get_text_stream("stderr"),
                           item_show_func=lambda p: p[0].name if p else None) as bar:
        for src, out in bar:
            try:
                labels, trial, used = label_one(src, out)  # the input's point counts explain a low coverage
            except MocapError as exc:
                rows.append(Row(src, out, error=str(exc)))
                continue
            seen = labels.assignment >= 0
            conf = labels.confidence[seen]
            rows.append(Row(src, out, frames=int(seen.shape[0]), coverage=float(labels.coverage.mean()),
                            full_frames=float(seen.all(axis=1).mean()) if seen.size else 0.0,
                            mean_confidence=float(conf.mean()) if conf.size else None,
                            why=why_low(trial, labels), marker_model=used.marker_model,
                            model_why=used.why, model_chosen=used.chosen))
    for line in table(rows):
        echo(line)
    for r in rows:  # a trial the capture rule sent to another marker model than production's: why
        if r.model_chosen:
            echo(f"{r.source.name}: {r.model_why}")
    write_summary(rows, out_dir / SUMMARY_NAME)
    echo(f"wrote {sum(r.error is None for r in rows)} labelled trials and {out_dir / SUMMARY_NAME}")
    failed = [r for r in rows if r.error is not None]
    if failed:
        raise MocapError(f"{len(failed)} of {len(rows)} trials could not be labelled (see the table)")
    return rows


_HEAD = ("trial", "frames", "coverage", "full frames", "confidence", "marker model", "why low")


def _cells(r: Row) -> tuple[str, ...]:
    if r.error is not None:
        return (r.source.name, "-", "-", "-", "-", "-", f"FAILED: {r.error}")
    conf = "-" if r.mean_confidence is None else f"{r.mean_confidence:.2f}"
    return (r.source.name, str(r.frames), f"{r.coverage:.1%}", f"{r.full_frames:.1%}", conf, r.marker_model,
            r.why)


def table(rows: Sequence[Row]) -> list[str]:
    """The summary as aligned text lines: one header, one line per trial."""
    cells = [_HEAD, *(_cells(r) for r in rows)]
    widths = [max(len(c[i]) for c in cells) for i in range(len(_HEAD) - 1)]
    return ["  ".join([*(c[i].ljust(widths[i]) for i in range(len(widths))), c[-1]]).rstrip() for c in cells]


def write_summary(rows: Sequence[Row], path: Path) -> None:
    """The same table as CSV (numbers unformatted), for a spreadsheet or a lab's own scripts."""
    with path.open("w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh)
        w.writerow(["trial", "output", "marker_model", "why_marker_model", "frames", "coverage",
                    "full_frames", "mean_confidence", "why_low", "error"])
        for r in rows:
            conf = "" if r.mean_confidence is None else round(r.mean_confidence, 4)
            w.writerow([str(r.source), str(r.output) if r.error is None else "", r.marker_model, r.model_why,
                        r.frames, round(r.coverage, 4), round(r.full_frames, 4), conf, r.why, r.error or ""])
