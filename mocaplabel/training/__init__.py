"""Train a labelling model from labelled trials: the full solver, its hit rates, optional partial solvers.

``train`` is the one entry point for the CLI, the workers and the benchmarks, so every path trains the
same way. Progress goes through a callback ``progress(fraction, message)``.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from .. import __version__
from ..captures import other_markers
from ..corruption import corrupt
from ..dataset import labelled_frames, subject_id
from ..errors import TrainingDataError
from ..labelling import Labeller, LabellingOptions
from ..markers import MarkerModel
from ..model import LabellingModel
from ..solver import Solver
from ..subject import fit_subject_prior
from ..trial import Trial
from ..variation import vary
from ..verify import fit_verifier
from .occlusion import make_occlusion_model

Progress = Callable[[float, str], None]


@dataclass(frozen=True)
class TrainConfig:
    """Settings of a training run; ``solver`` holds keyword arguments of :class:`Solver`."""

    step: int = 4  # use every step-th frame: neighbouring frames add little but cost time
    seed: int = 0
    solver: dict = field(default_factory=dict)
    partial_subsets: tuple[tuple[str, ...], ...] = ()  # partial solvers to train (marker names)
    partial_solver: dict = field(default_factory=dict)
    hit_rate_frames: int = 2000
    hit_rate_occlusions: int = 0  # full solver: measured without occlusion (it cannot label those)
    partial_hit_rate_occlusions: int = 4  # partial solvers: with occlusions, where they must work
    hit_rate_ghosts: int = 2
    decide_ratio: float = 0.15  # chosen with the covariance score: see BENCHMARKS.md, issue 2
    # occlusion-tolerant full-solver search (mocaplabel.occluded) instead of the partial-solver matrix:
    # pair classifiers + occlusion mining on the training frames, rules stored with the model; with two
    # subjects or more also the subject prior, and the model labels trials adapted to their person. The
    # default: the best configuration measured (BENCHMARKS.md, issue 3; benchmarks/results/captures.md)
    occlusion_search: bool = True
    occlusion_mining: dict = field(default_factory=dict)  # keyword arguments of mine_occluded
    # synthetic people placed as other labs place (mocaplabel.variation settings); empty: off
    variation: dict = field(default_factory=dict)
    # occlusion mining keeps the training trials' other physical markers in its clouds (and mines
    # complete frames too), so a model labels its markers inside a whole capture (mocaplabel.captures)
    capture_mining: bool = True

    @classmethod
    def fast(cls, **kw: object) -> TrainConfig:
        """Small settings for tests: seconds, not minutes; still a real model (full solver only unless
        ``occlusion_search=True`` is passed)."""
        solver = {"max_per_kind": 300, "n_negatives": 4000, "mining_rounds": 8, "mining_frames": 400}
        kw = {"occlusion_search": False, **kw}
        return cls(step=8, solver=solver, partial_solver=dict(solver), hit_rate_frames=300, **kw)


def measure_hit_rates(
    solver: Solver, frames: np.ndarray, rng: np.random.Generator, *, n_frames: int, occlusions: int,
    ghosts: int, decide_ratio: float,
) -> np.ndarray:
    """Per model marker: correct / assigned over corrupted frames (NaN off the solver's markers)."""
    pick = rng.choice(len(frames), size=min(n_frames, len(frames)), replace=False)
    clouds = corrupt(frames[pick], rng, n_occluded=occlusions, n_ghosts=ghosts)
    correct = np.zeros(frames.shape[1])
    assigned = np.zeros(frames.shape[1])
    sols, nsol, _, _ = solver.solve_many(clouds.points, clouds.offsets)
    for f in range(clouds.n_frames):
        if nsol[f] == 0:
            continue
        a = solver.decide(clouds.frame(f), sols[f, : nsol[f]], decide_ratio)
        on = a >= 0
        assigned[on] += 1
        correct[on & (a == clouds.truth[f])] += 1
    rates = np.full(frames.shape[1], np.nan)
    mk = solver.markers_
    # Laplace-smoothed so a marker never seen assigned does not claim certainty
    rates[mk] = (correct[mk] + 1.0) / (assigned[mk] + 2.0)
    return rates


def measure_occluded_hit_rates(model: LabellingModel, frames: np.ndarray, rng: np.random.Generator, *,
                               n_frames: int = 600, occlusions: Sequence[int] = (1, 2, 3, 4, 5),
                               ghosts: int = 2) -> np.ndarray:
    """Per model marker: correct / assigned of the occlusion search (the model's own rules, before any
    hit-rate target) over ``n_frames`` corrupted clouds for each occlusion count, Laplace-smoothed.

    An occlusion model labels frames with hidden markers and ghosts, so the hit rate its confidence and
    the thesis' target hit rate stand on must be measured there, not on complete frames. Measured on the
    frames given (the training subjects', unless a caller holds validation frames), so it is optimistic
    for a new person; ``BENCHMARKS.md`` compares it with the test subjects' rates."""
    labeller = Labeller(model, LabellingOptions(
        rules={"occlusion_search": True, "min_hit_rate": 0.0, "min_confidence": 0.0}, adapt_subject=False))
    n = frames.shape[1]
    correct, assigned = np.zeros(n), np.zeros(n)
    for k in occlusions:
        pick = rng.choice(len(frames), size=min(n_frames, len(frames)), replace=False)
        clouds = corrupt(frames[pick], rng, n_occluded=k, n_ghosts=ghosts)
        a, _ = labeller.label_frames(clouds.points, clouds.offsets)
        on = a >= 0
        assigned += on.sum(axis=0)
        correct += (on & (a == clouds.truth)).sum(axis=0)
    return (correct + 1.0) / (assigned + 2.0)


def calibrate_occlusion_model(model: LabellingModel, frames: np.ndarray, rng: np.random.Generator, *,
                              n_frames: int) -> None:
    """In place: the full solver's hit rates become the occlusion search's own
    (:func:`measure_occluded_hit_rates`), and the model's meta says how they were measured."""
    model.hit_rates[0] = measure_occluded_hit_rates(model, frames, rng, n_frames=n_frames)
    model.meta.setdefault("training", {})["hit_rates"] = (
        f"full solver: occlusion search on {n_frames} training frames per occlusion count 1-5, 2 ghosts")


def _train_parts(trials: Sequence[Trial], marker_model: MarkerModel, config: TrainConfig, report: Progress,
                 motion: str) -> LabellingModel:
    """One ordinary model per body part of ``marker_model``, trained on the same trials (each part's
    capture mining keeps the other parts' markers in its clouds), joined by
    :meth:`LabellingModel.composite`."""
    started = time.time()
    names = list(marker_model.parts)
    parts = []
    for k, name in enumerate(names):
        def sub(f: float, m: str, k: int = k, name: str = name) -> None:
            report((k + f) / len(names), f"{name}: {m}")

        parts.append(train(trials, marker_model.part(name), config, sub, motion))
    meta = {"code_version": __version__, "created": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
            "training": {"parts": names, "seconds": round(time.time() - started, 1),
                         "trials": parts[0].meta["training"]["trials"],
                         "subjects": parts[0].meta["training"]["subjects"],
                         # what lab calibration and the lineage read as the model's training settings
                         "config": parts[0].meta["training"]["config"],
                         "frames": parts[0].meta["training"]["frames"]}}
    return LabellingModel.composite(marker_model, parts, motion, meta)


def train(
    trials: Sequence[Trial],
    marker_model: MarkerModel,
    config: TrainConfig | None = None,
    progress: Progress | None = None,
    motion: str = "gait",
) -> LabellingModel:
    """Fit a model on labelled ``trials`` (every marker of ``marker_model`` must be findable; an optional
    one that some trial lacks is left out of the model, :meth:`MarkerModel.trained_on`)."""
    config = config or TrainConfig()
    marker_model = marker_model.trained_on(trials)
    report = progress or (lambda _f, _m: None)
    started = time.time()
    if marker_model.parts:
        return _train_parts(trials, marker_model, config, report, motion)
    frames, groups = labelled_frames(trials, marker_model, config.step)
    if config.variation:
        frames, groups = vary(frames, groups, marker_model.markers, config.variation, config.seed)
    report(0.02, f"{len(frames)} frames of {len(set(groups))} subjects")
    n_solvers = 1 + len(config.partial_subsets)
    rng = np.random.default_rng(config.seed)

    # with the occlusion search, its mining rounds take most of the time: the bar gives them half
    solvers_end = 0.45 if config.occlusion_search else 0.95

    def sub(k: int) -> Progress:
        return lambda f, m: report(0.05 + (solvers_end - 0.05) * (k + f) / n_solvers, m)

    full = Solver(seed=config.seed, **config.solver).fit(frames, groups, progress=sub(0))
    solvers = [full]
    rates = [measure_hit_rates(full, frames, rng, n_frames=config.hit_rate_frames,
                               occlusions=config.hit_rate_occlusions, ghosts=config.hit_rate_ghosts,
                               decide_ratio=config.decide_ratio)]
    for k, names in enumerate(config.partial_subsets, start=1):
        idx = [marker_model.markers.index(n) for n in names]
        # partial solvers have no wide tier: "none" is their right answer when their markers are hidden
        partial = {"fallback_widen": 1.0, **config.partial_solver}
        s = Solver(markers=idx, seed=config.seed + k, **partial).fit(frames, groups, sub(k))
        solvers.append(s)
        rates.append(measure_hit_rates(s, frames, rng, n_frames=config.hit_rate_frames,
                                       occlusions=config.partial_hit_rate_occlusions,
                                       ghosts=config.hit_rate_ghosts, decide_ratio=config.decide_ratio))
    meta = {
        "code_version": __version__,
        "created": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "training": {
            # "<folder>/<file>": portable across machines, unlike the absolute path
            "trials": [str(Path(*Path(t.source).parts[-2:])) if t.source else None for t in trials],
            "subjects": sorted({subject_id(t) for t in trials}),
            "frames": len(frames),
            "config": asdict(config),
            "seconds": round(time.time() - started, 1),
            "full_solver": {"classifiers": len(full.kinds_), "pool": int(full.pool_size_),
                            "mining": full.mining_log_},
        },
    }
    model = LabellingModel(marker_model, solvers, rates, motion=motion, decide_ratio=config.decide_ratio,
                           meta=meta)
    if config.occlusion_search:
        extra = other_markers(trials, marker_model, config.step) if config.capture_mining else None
        if extra is not None and len(extra) < len(frames):
            # the variation's synthetic people follow the real frames (variation.vary) and have no other
            # markers of their own: NaN rows, as a trial with fewer other markers is padded
            pad = np.full((len(frames) - len(extra), *extra.shape[1:]), np.nan)
            extra = np.concatenate([extra, pad])
        mining = dict(config.occlusion_mining)
        if extra is not None and extra.shape[1]:
            mining = {"occlusions": (0, 1, 2, 3, 4, 5), **mining}
            model.meta["training"]["capture_mining"] = f"up to {extra.shape[1]} other markers a frame"
        else:
            extra = None
        rounds = int(mining.get("rounds", 4))
        done = iter(range(1, rounds + 1))
        report(solvers_end, "occlusion mining")
        make_occlusion_model(model, frames, groups, mining=mining, extra=extra,
                             progress=lambda m: report(solvers_end + 0.45 * next(done, rounds) / rounds, m))
        # the per-marker check's statistics ride along; the rule stays off until asked for
        # (LabellingRules.verify_markers, `mocaplabel eval --max-deviation`)
        model.verifier = fit_verifier(model.solvers[0], frames, groups)
        try:  # needs two subjects or more; without it the adapt_subject rule is refused, nothing else
            model.subject_prior = fit_subject_prior(model.solvers[0], frames, groups)
            # the measured best: trials checked against their own person, single frames against any
            # person (README, BENCHMARKS.md "Issue 3, fifth session")
            model.rules = dataclasses.replace(model.rules, adapt_subject=True, verify_markers=True)
            model.meta["labelling_rules"] = model.rules.to_dict()
        except TrainingDataError as exc:
            model.meta["subject_prior"] = f"not fitted: {exc}"
        report(0.95, "measuring the occlusion search's hit rates")
        calibrate_occlusion_model(model, frames, rng, n_frames=config.hit_rate_frames)
    report(1.0, f"trained {n_solvers} solver(s)")
    return model
