"""Capturability of a marker model (thesis §6.1): which markers a trained model can label, and how safely.

For each occlusion count k (and g ghosts per frame), labelled frames are corrupted as in chapter 5 and
every solver of the model proposes its labelling. Per marker:

- **best hit rate**: the highest correct / assigned of any single solver (or of the labeller, below) that
  assigned the marker at least ``min_assigned`` times (fewer answers prove nothing; None when none answers
  that often), with the share of present frames it answered (its coverage) and which one it was;
- **labeller**: what the whole model (its rules, its labelling matrix or occlusion search) achieves:
  precision and recall. When it beats every single solver (with enough answers) it is the best hit rate,
  since it is what a user gets (``best_source``: "labeller" or "solver k").

A marker whose best hit rate is low even without occlusion cannot be told apart by this marker set (a
symmetry, too few markers on its segment); one whose rate falls fast with k needs its neighbours to be
seen. ``supports`` is the largest k up to which the best hit rate stays at or above ``target``.
Pure computation; the CLI renders the table and the plot.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

import numpy as np

from .dataset import labelled_frames
from .errors import MocapError
from .evaluation import make_clouds, score
from .labelling import Labeller, LabellingOptions
from .labelling.matrix import proposals
from .model import LabellingModel

Progress = Callable[[float, str], None]


def capturability(model: LabellingModel, frames: np.ndarray | Sequence, *,
                  occlusions: Sequence[int] = (0, 1, 2, 3, 4, 5), ghosts: int = 2, near_fraction: float = 0.5,
                  n_frames: int | None = 1000, seed: int = 0, step: int = 1, min_assigned: int = 20,
                  target: float = 0.99, progress: Progress | None = None) -> dict:
    """The report (JSON-serialisable). ``frames``: canonical labelled frames (F, n, 3) or labelled trials
    (read with the model's marker model, every ``step``-th frame)."""
    if model.parts:  # each part is its own model with its own solvers
        raise MocapError(f"capturability reads one model's solvers; {model.marker_model.name} is a model by "
                         "body part: measure a part (its parts' models are ordinary ones)")
    if not isinstance(frames, np.ndarray):
        frames, _ = labelled_frames(frames, model.marker_model, step)
    report = progress or (lambda _f, _m: None)
    labeller = Labeller(model, LabellingOptions(adapt_subject=False))
    n = model.marker_model.n
    rows: list[dict] = []
    for i, k in enumerate(occlusions):
        cl = make_clouds(frames, occlusions=int(k), ghosts=ghosts, near_fraction=near_fraction,
                         n_frames=n_frames, seed=seed)
        # every solver on every frame (F, solvers, n): what each could answer alone
        props = proposals(model, cl.points, cl.offsets, labeller.settings.node_budget)
        truth = cl.truth[:, None, :]
        assigned = (props >= 0).sum(axis=0)  # (solvers, n)
        correct = ((props >= 0) & (props == truth)).sum(axis=0)
        present = (cl.truth >= 0).sum(axis=0)
        with np.errstate(invalid="ignore", divide="ignore"):
            rate = np.where(assigned >= max(1, min_assigned), correct / assigned, np.nan)
        a, _ = labeller.label_frames(cl.points, cl.offsets)
        mine = score(a, cl.truth)
        own_assigned = np.asarray(mine["per_marker"]["assigned"])
        markers = []
        for j in range(n):
            col = rate[:, j]
            best = int(np.nanargmax(col)) if np.isfinite(col).any() else -1
            best_rate = None if best < 0 else float(col[best])
            best_assigned = 0 if best < 0 else int(assigned[best, j])
            source = None if best < 0 else f"solver {best}"
            own = mine["marker_rates"][j]["precision"]
            if own_assigned[j] >= max(1, min_assigned) and (best_rate is None or own > best_rate):
                best_rate, best_assigned, source = own, int(own_assigned[j]), "labeller"
            markers.append({
                "best_hit_rate": best_rate,
                "best_source": source,
                "best_solver": best,
                "best_solver_markers": None if best < 0 else [model.markers[m] for m in
                                                              _solver_markers(model, best)],
                "coverage": float(best_assigned / present[j]) if present[j] else 0.0,
                "assigned": best_assigned,
                "most_answers": int(assigned[:, j].max()),  # by any solver, counted or not
                "present": int(present[j]),
                "labeller_precision": own, "labeller_recall": mine["marker_rates"][j]["recall"],
            })
        rows.append({"occlusions": int(k), "frames": cl.n_frames, "markers": markers})
        report((i + 1) / len(occlusions), f"{k} occlusions done")
    supports = []
    for j in range(n):
        ok = -1
        for row in rows:
            r = row["markers"][j]["best_hit_rate"]
            if r is None or r < target:
                break
            ok = row["occlusions"]
        supports.append(ok)
    return {"markers": list(model.markers), "marker_model": model.marker_model.name,
            "solvers": len(model.solvers), "ghosts": ghosts, "near_fraction": near_fraction, "seed": seed,
            "source_frames": len(frames), "min_assigned": min_assigned, "target": target,
            "occlusions": [int(k) for k in occlusions], "rows": rows, "supports": supports}


def _solver_markers(model: LabellingModel, k: int) -> list[int]:
    """Model marker indices of solver k (all markers when a solver does not say)."""
    markers = getattr(model.solvers[k], "markers_", None)
    return list(range(model.marker_model.n)) if markers is None else [int(m) for m in np.sort(markers)]


def table(report: dict) -> str:
    """Markdown: per marker, best hit rate (coverage of that solver) at each occlusion count, and the
    largest occlusion count it supports at the target."""
    occ = report["occlusions"]
    head = " | ".join(f"{k} occl." for k in occ)
    lines = [f"| marker | {head} | ≥ {100 * report['target']:g}% up to |", "|---" * (len(occ) + 2) + "|"]
    for j, name in enumerate(report["markers"]):
        cells = []
        for row in report["rows"]:
            m = row["markers"][j]
            r = m["best_hit_rate"]
            cells.append("—" if r is None else f"{_pct(r)} ({100 * m['coverage']:.0f}%)")
        sup = report["supports"][j]
        lines.append(f"| {name} | " + " | ".join(cells) + f" | {'never' if sup < 0 else f'{sup} occl.'} |")
    return "\n".join(lines)


def _pct(x: float) -> str:
    if x >= 0.9999:
        return f"{100 * x:.3f}%"
    return f"{100 * x:.2f}%" if not math.isnan(x) else "—"
