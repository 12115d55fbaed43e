"""The thesis' evaluation protocol (chapter 5) on any labelled trials, and its tables and plot.

Per frame: shuffle the candidates, hide k random markers, add g ghosts (near a real marker, like a wrong
2D match, or uniform in the body's box), label, compare with the truth. Rates, per marker and overall:

- FA (false assignments) = wrong assignments / assignments (a hidden marker given a ghost is wrong);
- FO (false occlusions) = present markers left unassigned / markers left unassigned, the thesis'
  "wrong occlusion assignments vs total occlusion assignments" (Table 5.3's counts fit this ratio);
- missed = present markers left unassigned / present markers (FO as a fraction of what could be found);
- precision = correct / assigned, recall = correct / present, F1.

The target-hit-rate grid (Tables 5.4/5.5) varies :attr:`LabellingRules.min_hit_rate` on one model: a
vote counts only from solvers whose measured hit rate reaches the target. The thesis retrained an
ensemble per target; filtering one mined ensemble is the same selection without the retraining.

Every labelling here goes through a :class:`~mocaplabel.labelling.Labeller` and the method production
uses: ``label_frames`` for frames labelled on their own, ``label_sequence`` for a trial's clouds.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence

import numpy as np

from .corruption import Clouds, corrupt
from .dataset import labelled_frames
from .labelling import Labeller, LabellingOptions
from .model import LabellingModel
from .temporal import consolidate, tracklets_from_clouds

TARGETS = (0.99, 0.999, 0.9999, 0.99999)
OCCLUSIONS = (1, 2, 3, 4, 5)
Progress = Callable[[float, str], None]


def make_clouds(frames: np.ndarray, *, occlusions: int, ghosts: int, near_fraction: float = 0.5,
                n_frames: int | None = None, seed: int = 0) -> Clouds:
    """Corrupted clouds from canonical labelled frames (F, n, 3); ``n_frames`` samples with replacement
    (None: every frame once). Frames missing a marker keep it missing (it counts as hidden)."""
    rng = np.random.default_rng([seed, occlusions, ghosts])
    pick = np.arange(len(frames)) if n_frames is None else rng.integers(len(frames), size=n_frames)
    return corrupt(frames[pick], rng, n_occluded=occlusions, n_ghosts=ghosts, near_fraction=near_fraction)


def score(assignment: np.ndarray, truth: np.ndarray) -> dict:
    """Counts and rates from assignments and truth, both (F, n) candidate indices with -1 = none."""
    present = truth >= 0
    assigned = assignment >= 0
    correct = assigned & (assignment == truth)
    wrong = assigned & ~correct
    unassigned = ~assigned
    false_occ = unassigned & present
    per = {
        "assigned": assigned.sum(axis=0), "wrong": wrong.sum(axis=0), "correct": correct.sum(axis=0),
        "present": present.sum(axis=0), "unassigned": unassigned.sum(axis=0),
        "false_occlusions": false_occ.sum(axis=0),
    }
    total = {k: int(v.sum()) for k, v in per.items()}
    return {"per_marker": {k: [int(x) for x in v] for k, v in per.items()}, "total": total,
            "rates": _rates(total), "marker_rates": [_rates({k: int(v[j]) for k, v in per.items()})
                                                      for j in range(truth.shape[1])]}


def _rates(c: dict) -> dict:
    def div(a: float, b: float) -> float:
        return float(a) / b if b else 0.0

    precision, recall = div(c["correct"], c["assigned"]), div(c["correct"], c["present"])
    return {"fa": div(c["wrong"], c["assigned"]), "fo": div(c["false_occlusions"], c["unassigned"]),
            "missed": div(c["false_occlusions"], c["present"]), "precision": precision, "recall": recall,
            "f1": div(2 * precision * recall, precision + recall)}


def evaluate(model: LabellingModel, frames: np.ndarray | Sequence, *, occlusions: int = 4, ghosts: int = 2,
             near_fraction: float = 0.5, n_frames: int | None = 2000, seed: int = 0, step: int = 1,
             options: LabellingOptions | None = None, grid: bool = False,
             targets: Sequence[float] = TARGETS, grid_occlusions: Sequence[int] = OCCLUSIONS,
             progress: Progress | None = None) -> dict:
    """Run the protocol. ``frames``: canonical labelled frames (F, n, 3) or labelled trials (read with the
    model's marker model every ``step``-th frame). Returns a JSON-serialisable report: the main run at
    ``occlusions``/``ghosts`` and, with ``grid``, FA/FO for every target x occlusion count. Frames are
    sampled across trials, so they are labelled on their own (``Labeller.label_frames``, no subject
    adaptation: :func:`evaluate_subject` measures that per trial)."""
    if not isinstance(frames, np.ndarray):
        frames, _ = labelled_frames(frames, model.marker_model, step)
    report = progress or (lambda _f, _m: None)
    options = dataclasses.replace(options or LabellingOptions(), adapt_subject=False)
    labeller = Labeller(model, options)
    clouds = make_clouds(frames, occlusions=occlusions, ghosts=ghosts, near_fraction=near_fraction,
                         n_frames=n_frames, seed=seed)
    assignment, _ = labeller.label_frames(clouds.points, clouds.offsets)
    out = {
        "markers": list(model.markers), "frames": clouds.n_frames, "source_frames": len(frames),
        "occlusions": occlusions, "ghosts": ghosts, "near_fraction": near_fraction, "seed": seed,
        "rules": labeller.rules.to_dict(), "solvers": len(model.solvers), **score(assignment, clouds.truth),
    }
    report(0.2 if grid else 1.0, f"FA {out['rates']['fa']:.4%}, FO {out['rates']['fo']:.2%}")
    if grid:
        by_target = [Labeller(model, dataclasses.replace(options, rules={**options.rules,
                                                                         "min_hit_rate": float(tau)}))
                     for tau in targets]
        cells = []
        for i, k in enumerate(grid_occlusions):
            cl = make_clouds(frames, occlusions=k, ghosts=ghosts, near_fraction=near_fraction,
                             n_frames=n_frames, seed=seed)
            for tau, target in zip(targets, by_target, strict=True):
                a, _ = target.label_frames(cl.points, cl.offsets)
                s = score(a, cl.truth)
                cells.append({"target": float(tau), "occlusions": int(k), **s["rates"], "total": s["total"]})
            report(0.2 + 0.8 * (i + 1) / len(grid_occlusions), f"grid: {k} occlusions done")
        out["grid"] = cells
    return out


def trial_clouds(trial, marker_model, index: int, *, occlusions: int, ghosts: int, near_fraction: float = 0.5,
                 seed: int = 0, step: int = 1, first: int | None = None) -> Clouds:
    """One labelled trial as a clinic's upload for the per-trial protocol: every (``step``-th; the
    ``first`` ones only, when given) frame corrupted once, seed ``seed * 1000 + index``."""
    frames, _ = labelled_frames([trial], marker_model, step)
    return make_clouds(frames[:first], occlusions=occlusions, ghosts=ghosts, near_fraction=near_fraction,
                       seed=seed * 1000 + index)


def label_trials(labeller: Labeller, trials: Sequence, *, occlusions: int = 4, ghosts: int = 2,
                 near_fraction: float = 0.5, seed: int = 0, step: int = 1, first: int | None = None,
                 progress: Progress | None = None) -> list[tuple[Clouds, np.ndarray, dict | None]]:
    """The per-trial protocol's labelling: per labelled trial, its clouds (:func:`trial_clouds`, trial
    ``i`` seeded ``seed * 1000 + i``; its ``first`` frames only, when given) labelled together by
    ``Labeller.label_sequence``, as a clinic's upload is. Returns (clouds, assignment, subject summary)
    per trial."""
    report = progress or (lambda _f, _m: None)
    out = []
    for i, trial in enumerate(trials):
        cl = trial_clouds(trial, labeller.model.marker_model, i, occlusions=occlusions, ghosts=ghosts,
                          near_fraction=near_fraction, seed=seed, step=step, first=first)
        a, _, subject = labeller.label_sequence(cl.points, cl.offsets)
        out.append((cl, a, subject))
        report((i + 1) / len(trials), f"trial {i + 1}/{len(trials)}")
    return out


def evaluate_subject(model: LabellingModel, trials: Sequence, *, occlusions: int = 4, ghosts: int = 2,
                     near_fraction: float = 0.5, seed: int = 0, step: int = 1,
                     options: LabellingOptions | None = None, progress: Progress | None = None) -> dict:
    """The protocol per trial, for subject adaptation (refused when the model cannot adapt): every
    (``step``-th) frame of each labelled trial is corrupted once and the trial's clouds are labelled
    together (:func:`label_trials`). Rates pooled over the trials; the report adds each trial's profile
    summary."""
    labeller = Labeller(model, dataclasses.replace(options or LabellingOptions(), adapt_subject=True))
    done = label_trials(labeller, trials, occlusions=occlusions, ghosts=ghosts, near_fraction=near_fraction,
                        seed=seed, step=step, progress=progress)
    a = np.concatenate([d[1] for d in done]) if done else np.zeros((0, model.marker_model.n), dtype=np.int64)
    t = np.concatenate([d[0].truth for d in done]) if done else a.copy()
    return {"markers": list(model.markers), "frames": len(t), "trials": len(done),
            "occlusions": occlusions, "ghosts": ghosts, "near_fraction": near_fraction, "seed": seed,
            "rules": labeller.rules.to_dict(), "solvers": len(model.solvers),
            "profiles": [d[2] if d[2] and d[2]["frames"] else None for d in done], **score(a, t)}


def _pct(x: float, digits: int = 2) -> str:
    return f"{100 * x:.{digits}f}%"


def marker_table(report: dict) -> str:
    """Table 5.3 layout (markdown): FA #, FA %, FO #, FO % per marker and the average row."""
    per, mr = report["per_marker"], report["marker_rates"]
    lines = ["| Marker | FA # | FA % | FO # | FO % |", "|---|---|---|---|---|"]
    for j, name in enumerate(report["markers"]):
        lines.append(f"| {name} | {per['wrong'][j]} | {_pct(mr[j]['fa'], 3)} | "
                     f"{per['false_occlusions'][j]} | {_pct(mr[j]['fo'])} |")
    n = len(report["markers"])
    r = report["rates"]
    lines.append(f"| Average | {sum(per['wrong']) / n:.1f} | {_pct(r['fa'], 3)} | "
                 f"{sum(per['false_occlusions']) / n:.0f} | {_pct(r['fo'])} |")
    return "\n".join(lines)


def grid_tables(report: dict) -> str:
    """Tables 5.4 (FA) and 5.5 (FO), and missed (FO is 100 % whenever nothing is truly hidden, so it says
    nothing about complete frames): rows occlusions per frame, columns target hit rate."""
    cells = report.get("grid", [])
    if not cells:
        return ""
    targets = sorted({c["target"] for c in cells})
    occ = sorted({c["occlusions"] for c in cells})
    by = {(c["occlusions"], c["target"]): c for c in cells}
    out = []
    for key, title in (("fa", "False assignments rate"), ("fo", "False occlusions rate"),
                       ("missed", "Missed (present markers left unassigned / present)")):
        out.append(f"{title} (rows: occlusions per frame; columns: target hit rate)\n")
        out.append("| occlusions | " + " | ".join(_pct(t, 3) for t in targets) + " |")
        out.append("|---" * (len(targets) + 1) + "|")
        for k in occ:
            out.append(f"| {k} | " + " | ".join(_pct(by[(k, t)][key], 3 if key == "fa" else 2)
                                                for t in targets) + " |")
        out.append("")
    return "\n".join(out)


def plot_fa_fo(report: dict, path: str) -> None:
    """Figure 5.2: FA (x) vs FO (y), one line per occlusion count, one dot per target hit rate."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cells = report["grid"]
    fig, ax = plt.subplots(figsize=(6, 4.5), dpi=120)
    for k in sorted({c["occlusions"] for c in cells}):
        row = sorted((c for c in cells if c["occlusions"] == k), key=lambda c: c["target"])
        ax.plot([100 * c["fa"] for c in row], [100 * c["fo"] for c in row], "o-", label=f"{k} occlusions")
    ax.set_xlabel("false assignments (%)")
    ax.set_ylabel("false occlusions (%)")
    ax.set_title("FA vs FO; dots: target hit rate " + ", ".join(f"{100 * t:g}%" for t in
                                                                 sorted({c['target'] for c in cells})),
                 fontsize=8)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def evaluate_temporal(model: LabellingModel, sequences: Sequence[np.ndarray], *, occlusions: int = 4,
                      ghosts: int = 2, near_fraction: float = 0.5, gate: float = 20.0, seed: int = 0,
                      options: LabellingOptions | None = None) -> dict:
    """Per-frame labelling with and without temporal consolidation on consecutive frames.

    ``sequences``: canonical labelled frames (T, n, 3) of each trial, in time order (every frame). Every
    frame is corrupted independently and re-shuffled, so tracklets come from nearest-neighbour continuity
    (:func:`mocaplabel.temporal.tracklets_from_clouds`), the harder of the two cases."""
    labeller = Labeller(model, options)
    rng = np.random.default_rng([seed, occlusions, ghosts, 17])
    per, cons, truth = [], [], []
    for frames in sequences:
        cl = corrupt(frames, rng, n_occluded=occlusions, n_ghosts=ghosts, near_fraction=near_fraction)
        a, _ = labeller.label_frames(cl.points, cl.offsets)
        ids = tracklets_from_clouds([cl.frame(f) for f in range(cl.n_frames)], gate=gate)
        per.append(a)
        cons.append(consolidate(ids, a, ghost_votes=True))
        truth.append(cl.truth)
    t = np.concatenate(truth)
    return {"frames": len(t), "occlusions": occlusions, "ghosts": ghosts, "gate": gate,
            "per_frame": score(np.concatenate(per), t)["rates"],
            "temporal": score(np.concatenate(cons), t)["rates"]}
