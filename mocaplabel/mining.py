"""Mining partial solvers (thesis §4.5.3): which marker subsets make small solvers with high hit rates.

A *candidate* is a marker subset. Its worth is measured, never assumed: :func:`evaluate_candidate` fits a
partial solver on the fit subjects and measures its per-marker hit rate (correct / assigned) on frames of
*other* subjects with occlusions and ghosts, because a small solver whose own member is hidden tends to
grab a neighbour or a ghost, and only held-out subjects show how often. A solver that finds no labelling
says "none" and that frame counts for nothing (neither hit nor miss), exactly as in the ensemble.

``evaluate_candidate(subset, data, settings)`` is a pure function of JSON-serialisable inputs (``data``
may be a :class:`MiningData` or its JSON spec, ``settings`` a :class:`MiningSettings` or its dict) and its
:class:`CandidateResult` round-trips through ``to_dict``/``from_dict``, so a job queue can fan it out.

Three searches drive it through an :data:`Evaluator` (a batch function ``subsets -> results``, which a
queue can replace): :func:`greedy_bottom_up` (Algorithm 4.1), :func:`greedy_top_down` (Algorithm 4.2)
and :class:`GeneticSearch` (boolean chromosomes, crossover, mutation by permutation/addition/subtraction,
selection by target hit rate preferring smaller solvers, 25 % die-out), seeded, budgeted, checkpointed.
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import asdict, dataclass, field
from functools import lru_cache
from itertools import combinations
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from .atomic import write_bytes_atomically
from .corruption import Clouds, corrupt
from .solver import Solver

if TYPE_CHECKING:
    from .model import LabellingModel, LabellingRules

Subset = tuple[int, ...]
Progress = Callable[[float, str], None]
Evaluator = Callable[[list[Subset]], list["CandidateResult"]]

FAST_SOLVER = {"max_per_kind": 300, "n_negatives": 4000, "mining_rounds": 8, "mining_frames": 400}


class PartialSolver(Solver):
    """A solver whose hard negatives come from whole clouds: every model marker (some hidden) + ghosts.

    :class:`Solver` mines its wrong labellings on clouds of its own markers only, so a partial solver never
    meets the neighbours it will grab in the ensemble, where it sees the whole body with markers hidden.
    Here the hidden markers include its own: a labelling found then is wrong by construction, which
    teaches it to say "none". The mining itself is :class:`Solver`'s, with these two options set.
    """

    def __init__(self, markers: list[int] | None = None, *, mining_occlusions: int = 4,
                 mining_whole_clouds: bool = True, fallback_widen: float = 1.0, **kw: object) -> None:
        # no wide tier: "none" is a partial solver's right answer when its own markers are hidden
        super().__init__(markers, mining_occlusions=mining_occlusions,
                         mining_whole_clouds=mining_whole_clouds, fallback_widen=fallback_widen, **kw)


# --------------------------------------------------------------------------- data and settings
@dataclass(frozen=True, eq=False)
class MiningData:
    """Canonical labelled frames split by subject: ``fit`` trains candidates, ``held`` measures them.

    fit_frames (F, n_model, 3) mm with fit_groups (F,) subject ids; held_frames (H, n_model, 3) from
    subjects disjoint from the fit ones. ``spec`` is the JSON description it was loaded from, if any.
    """

    fit_frames: np.ndarray
    fit_groups: np.ndarray
    held_frames: np.ndarray
    markers: tuple[str, ...]
    spec: dict | None = None
    _clouds: dict = field(default_factory=dict, repr=False)

    @property
    def n_model(self) -> int:
        return int(self.fit_frames.shape[1])

    @classmethod
    def from_frames(cls, frames: np.ndarray, groups: np.ndarray, held_subjects: Iterable[str],
                    markers: Sequence[str], held_step: int = 1) -> MiningData:
        """Split labelled frames by subject; ``held_step`` thins the held-out frames."""
        groups = np.asarray(groups)
        held = np.isin(groups, list(held_subjects))
        if held.all() or not held.any():
            raise ValueError("need both fit and held-out subjects to measure hit rates honestly")
        return cls(frames[~held], groups[~held], frames[held][::held_step], tuple(markers))

    @classmethod
    def from_spec(cls, spec: dict) -> MiningData:
        """Load from a JSON spec ``{"files": [...], "marker_model": "helen-hayes-15", "step": 4,
        "held_subjects": [...], "held_step": 1}`` (cached per process: workers reuse it)."""
        return _load_spec(json.dumps(spec, sort_keys=True))

    def clouds(self, settings: MiningSettings) -> Clouds:
        """The held-out clouds every candidate is measured on: the same ones for all candidates (common
        random numbers), so two candidates' hit rates differ by the solvers, not by the draw."""
        key = (settings.n_frames, settings.occlusions, settings.ghosts, settings.near_fraction, settings.seed)
        if key not in self._clouds:
            rng = np.random.default_rng([settings.seed, 7919])
            pick = rng.integers(len(self.held_frames), size=settings.n_frames)
            self._clouds[key] = corrupt(self.held_frames[pick], rng, n_occluded=settings.occlusions,
                                        n_ghosts=settings.ghosts, near_fraction=settings.near_fraction)
        return self._clouds[key]


@lru_cache(maxsize=4)
def _load_spec(spec_json: str) -> MiningData:
    from .dataset import labelled_frames
    from .io import read_trial
    from .markers import load_marker_model

    spec = json.loads(spec_json)
    mm = load_marker_model(spec.get("marker_model", "helen-hayes-15"))
    trials = [read_trial(f) for f in spec["files"]]
    frames, groups = labelled_frames(trials, mm, int(spec.get("step", 4)))
    data = MiningData.from_frames(frames, groups, spec["held_subjects"], mm.markers,
                                  int(spec.get("held_step", 1)))
    return MiningData(data.fit_frames, data.fit_groups, data.held_frames, data.markers, spec)


@dataclass(frozen=True)
class MiningSettings:
    """How a candidate is fitted and measured. ``solver``: keyword arguments of :class:`Solver`.
    ``n_frames`` held-out clouds (with replacement) with ``occlusions`` hidden markers and ``ghosts``."""

    solver: dict = field(default_factory=lambda: dict(FAST_SOLVER))
    n_frames: int = 3000
    occlusions: int = 4
    ghosts: int = 2
    near_fraction: float = 0.5
    decide_ratio: float = 0.1
    seed: int = 0
    keep_solver: bool = False  # put the fitted solver in the result (assembly needs it; search does not)
    whole_cloud_mining: bool = True  # PartialSolver (negatives from whole clouds) instead of Solver
    mining_occlusions: int = 4

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> MiningSettings:
        return cls(**d)


@dataclass(frozen=True)
class CandidateResult:
    """Measured worth of one marker subset. hit_rates/assigned/present are per subset marker (in
    ``markers`` order); hit rate is Laplace-smoothed correct/assigned so a rarely answering solver cannot
    claim certainty. ``error`` is set (and rates are 0) when no solver could be fitted."""

    markers: Subset
    hit_rates: tuple[float, ...]
    assigned: tuple[int, ...]
    present: tuple[int, ...]
    answered: float = 0.0  # fraction of held-out clouds with at least one feasible labelling
    classifiers: int = 0
    seconds: float = 0.0
    error: str | None = None
    solver: dict | None = None

    @property
    def size(self) -> int:
        return len(self.markers)

    @property
    def fitness(self) -> float:
        """The thesis' fitness of a chromosome: the best of its markers' hit rates."""
        return max(self.hit_rates) if self.hit_rates else 0.0

    def rate_of(self, marker: int) -> float:
        return self.hit_rates[self.markers.index(marker)] if marker in self.markers else math.nan

    def meets(self, target: np.ndarray) -> np.ndarray:
        """(size,) bool: which of its markers reach their target hit rate."""
        return np.asarray(self.hit_rates) >= np.asarray(target)[list(self.markers)]

    def to_dict(self) -> dict:
        d = asdict(self)
        d["markers"] = list(self.markers)
        return d

    @classmethod
    def from_dict(cls, d: dict) -> CandidateResult:
        d = dict(d)
        for k in ("markers", "hit_rates", "assigned", "present"):
            d[k] = tuple(d[k])
        return cls(**d)


def solver_to_dict(solver: Solver) -> dict:
    """A fitted solver in the model file's solver layout (see :mod:`mocaplabel.model_io`), all of it:
    the wide-tier setting and the score's covariance travel with the classifiers."""
    from .model_io import solver_payload

    return solver_payload(solver)


def solver_from_dict(d: dict) -> Solver:
    from .model_io import solver_from

    return solver_from(d, int(d["n_model"]))[0]


def measure(solver: Solver, clouds: Clouds, decide_ratio: float) -> tuple[np.ndarray, ...]:
    """(correct, assigned, present) per model marker and the fraction of clouds answered."""
    n_model = clouds.truth.shape[1]
    correct = np.zeros(n_model, dtype=np.int64)
    assigned = np.zeros(n_model, dtype=np.int64)
    sols, nsol, _, _ = solver.solve_many(clouds.points, clouds.offsets)
    for f in np.flatnonzero(nsol):
        a = solver.decide(clouds.frame(f), sols[f, : nsol[f]], decide_ratio)
        on = a >= 0
        assigned[on] += 1
        correct[on & (a == clouds.truth[f])] += 1
    present = (clouds.truth >= 0).sum(axis=0)
    return correct, assigned, present, np.array([(nsol > 0).mean()])


def evaluate_candidate(subset: Sequence[int], data: MiningData | dict,
                       settings: MiningSettings | dict | None = None) -> CandidateResult:
    """Fit a partial solver on ``subset`` (model indices) and measure it on held-out clouds. Pure:
    the same inputs give the same result (seeded), so results can be cached and computed anywhere."""
    data = data if isinstance(data, MiningData) else MiningData.from_spec(data)
    if settings is None:
        settings = MiningSettings()
    elif isinstance(settings, dict):
        settings = MiningSettings.from_dict(settings)
    markers = tuple(sorted({int(m) for m in subset}))
    started = time.perf_counter()
    zeros = tuple(0 for _ in markers)
    try:
        if len(markers) < 2:
            raise ValueError("a partial solver needs 2 markers at least: no feature of Table 4.1 has fewer")
        if settings.whole_cloud_mining:
            solver: Solver = PartialSolver(list(markers), mining_occlusions=settings.mining_occlusions,
                                           seed=settings.seed, **settings.solver)
        else:  # partial solvers have no wide tier: "none" is their answer when their markers are hidden
            kw = {"fallback_widen": 1.0, **settings.solver}
            solver = Solver(markers=list(markers), seed=settings.seed, **kw)
        solver.fit(data.fit_frames, data.fit_groups)
    except (ValueError, IndexError) as exc:  # e.g. a subset with no feature, too few complete frames
        return CandidateResult(markers, tuple(0.0 for _ in markers), zeros, zeros,
                               seconds=round(time.perf_counter() - started, 3), error=str(exc))
    correct, assigned, present, answered = measure(solver, data.clouds(settings), settings.decide_ratio)
    mk = list(markers)
    rates = (correct[mk] + 1.0) / (assigned[mk] + 2.0)
    return CandidateResult(
        markers, tuple(float(r) for r in rates), tuple(int(a) for a in assigned[mk]),
        tuple(int(p) for p in present[mk]), answered=float(answered[0]), classifiers=len(solver.kinds_),
        seconds=round(time.perf_counter() - started, 3),
        solver=solver_to_dict(solver) if settings.keep_solver else None,
    )


def local_evaluator(data: MiningData | dict, settings: MiningSettings | dict | None = None,
                    progress: Progress | None = None) -> Evaluator:
    """An in-process :data:`Evaluator`; a queue-backed one maps ``evaluate_candidate`` over workers."""

    def run(subsets: list[Subset]) -> list[CandidateResult]:
        out = []
        for i, s in enumerate(subsets):
            out.append(evaluate_candidate(s, data, settings))
            if progress:
                progress((i + 1) / len(subsets), f"candidate {list(s)}: best hit rate {out[-1].fitness:.4f}")
        return out

    return run


def _targets(target: float | Sequence[float], n_model: int) -> np.ndarray:
    t = np.asarray(target, dtype=float)
    return np.full(n_model, float(t)) if t.ndim == 0 else t


class _Budget:
    """Evaluations of *new* subsets (cache hits are free) and wall time; shared by all searches."""

    def __init__(self, evaluate: Evaluator, max_evaluations: int | None, max_seconds: float | None,
                 cache: dict[Subset, CandidateResult] | None = None) -> None:
        self.evaluate, self.max_evaluations, self.max_seconds = evaluate, max_evaluations, max_seconds
        self.cache: dict[Subset, CandidateResult] = dict(cache or {})
        self.evaluations = 0
        self.started = time.monotonic()

    def exhausted(self) -> bool:
        over_n = self.max_evaluations is not None and self.evaluations >= self.max_evaluations
        over_t = self.max_seconds is not None and time.monotonic() - self.started >= self.max_seconds
        return over_n or over_t

    def get(self, subsets: Iterable[Subset]) -> list[CandidateResult]:
        """Results for the subsets within budget (in order; those beyond the budget are left out)."""
        wanted = list(dict.fromkeys(tuple(sorted(s)) for s in subsets))
        new = [s for s in wanted if s not in self.cache]
        if self.max_evaluations is not None:
            new = new[: max(0, self.max_evaluations - self.evaluations)]
        if new and not (self.max_seconds is not None and self.exhausted()):
            for r in self.evaluate(new):
                self.cache[r.markers] = r
            self.evaluations += len(new)
        return [self.cache[s] for s in wanted if s in self.cache]


def greedy_bottom_up(n_model: int, target: float | Sequence[float], evaluate: Evaluator, *,
                     start_size: int = 2, beam: int | None = None, max_evaluations: int | None = None,
                     max_seconds: float | None = None, progress: Progress | None = None,
                     ) -> list[CandidateResult]:
    """Algorithm 4.1: grow subsets one marker at a time; a subset reaching the target at one of its markers
    leaves the frontier for the output. The thesis starts at dimension 1; with no geometry in one or two
    points those never pass, so ``start_size`` skips them. ``beam`` keeps only the best frontier subsets
    per dimension (the exhaustive frontier grows as C(n, k)); ``None`` is the thesis' search."""
    tau = _targets(target, n_model)
    budget = _Budget(evaluate, max_evaluations, max_seconds)
    frontier = [tuple(c) for c in combinations(range(n_model), start_size)]
    found: dict[Subset, CandidateResult] = {}
    size = start_size
    while frontier and not budget.exhausted():
        results = budget.get(frontier)
        keep = []
        for r in results:
            if r.meets(tau).any():
                found[r.markers] = r
            else:
                keep.append(r)
        if progress:
            progress(size / n_model, f"dimension {size}: {len(results)} evaluated, {len(found)} found")
        if size >= n_model:
            break
        if beam is not None:
            keep = sorted(keep, key=lambda r: -r.fitness)[:beam]
        grown = {tuple(sorted((*r.markers, m))) for r in keep for m in range(n_model) if m not in r.markers}
        frontier = sorted(grown - set(found))
        size += 1
    return sorted(found.values(), key=lambda r: (r.size, -r.fitness, r.markers))


def greedy_top_down(n_model: int, target: float | Sequence[float], evaluate: Evaluator, *,
                    start: Sequence[int] | None = None, beam: int | None = None,
                    max_evaluations: int | None = None, max_seconds: float | None = None,
                    progress: Progress | None = None) -> list[CandidateResult]:
    """Algorithm 4.2: from the full set remove one marker at a time; children reaching the target go on
    shrinking, a subset none of whose children reaches it is output (the smallest solver that still
    does). ``start`` replaces the full set (e.g. to mine one body region); ``beam`` bounds how many
    passing children continue per round (``None``: all, the thesis)."""
    tau = _targets(target, n_model)
    budget = _Budget(evaluate, max_evaluations, max_seconds)
    full = tuple(sorted(start)) if start is not None else tuple(range(n_model))
    omega = budget.get([full])
    found: dict[Subset, CandidateResult] = {}
    seen: set[Subset] = {full}
    while omega and not budget.exhausted():
        next_omega: dict[Subset, CandidateResult] = {}
        unjudged: list[CandidateResult] = []
        for i, parent in enumerate(omega):
            children = [tuple(m for m in parent.markers if m != x) for x in parent.markers]
            children = [c for c in children if len(c) >= 2]
            results = budget.get(children)
            if len(results) < len(children):  # budget ran out mid-expansion: the parent is not judged
                unjudged = omega[i:]
                break
            passing = [r for r in results if r.meets(tau).any()]
            if not passing and parent.meets(tau).any():
                found[parent.markers] = parent
            for r in passing:
                if r.markers not in seen:
                    seen.add(r.markers)
                    next_omega[r.markers] = r
        omega = list(next_omega.values())
        if beam is not None:
            omega = sorted(omega, key=lambda r: (-r.fitness, r.size))[:beam]
        if budget.exhausted():  # what still reaches the target is output, if perhaps not minimal
            for r in [*unjudged, *omega]:
                if r.meets(tau).any():
                    found[r.markers] = r
        if progress:
            progress(1.0 - (omega[0].size / n_model if omega else 0.0),
                     f"{budget.evaluations} evaluated, {len(found)} found, {len(omega)} to shrink")
    return sorted(found.values(), key=lambda r: (r.size, -r.fitness, r.markers))


# --------------------------------------------------------------------------- genetic search
def _rank_key(r: CandidateResult, tau: np.ndarray) -> tuple:
    """Selection order: solvers meeting the target first, smaller first among them (they survive more
    occlusions), then higher fitness; the rest by fitness, then size."""
    if r.meets(tau).any():
        return (0, r.size, -r.fitness, r.markers)
    return (1, -r.fitness, r.size, r.markers)


class GeneticSearch:
    """The thesis' genetic search over boolean chromosomes (bit i = marker i in the subset).

    Each generation adds ``ceil(population / 3)`` offspring (each by crossover with probability
    ``crossover_rate``, else by mutation), evaluates the new ones, ranks everyone with
    :func:`_rank_key` and lets the worst ``die_out`` (25 %) die, which keeps the population size.
    Survivors that reach the target join the ensemble (``archive``). Everything random comes from one
    seeded generator whose state is checkpointed, so resuming gives the run an interruption never
    happened (with an evaluation budget; a time budget is by nature not reproducible).
    """

    VERSION = 1

    def __init__(self, n_model: int, target: float | Sequence[float], evaluate: Evaluator, *,
                 population: int = 12, min_size: int = 3, max_size: int | None = None,
                 init_sizes: tuple[int, int] = (4, 7), crossover_rate: float = 0.5,
                 mutation_weights: tuple[float, float, float] = (1.0, 1.0, 1.0), die_out: float = 0.25,
                 generations: int = 20, max_evaluations: int | None = None, max_seconds: float | None = None,
                 seed: int = 0, initial: Sequence[Sequence[int]] = (), checkpoint: str | Path | None = None,
                 progress: Progress | None = None) -> None:
        self.n_model = n_model
        self.target = _targets(target, n_model)
        self.evaluate = evaluate
        self.population_size = population
        self.min_size = min_size
        self.max_size = max_size or n_model
        self.init_sizes = init_sizes
        self.crossover_rate = crossover_rate
        self.mutation_weights = mutation_weights
        self.die_out = die_out
        self.generations = generations
        self.max_evaluations = max_evaluations
        self.max_seconds = max_seconds
        self.seed = seed
        self.initial = [tuple(sorted(int(m) for m in s)) for s in initial]
        self.checkpoint = Path(checkpoint) if checkpoint else None
        self.progress = progress
        self.rng = np.random.default_rng(seed)
        self.generation = 0
        self.population: list[Subset] = []
        self.archive: set[Subset] = set()
        self.history: list[dict] = []
        self._budget = _Budget(evaluate, max_evaluations, max_seconds)

    # ---------------------------------------------------------------- operators
    def _random(self) -> Subset:
        lo, hi = max(self.min_size, self.init_sizes[0]), min(self.max_size, self.init_sizes[1])
        k = int(self.rng.integers(lo, hi + 1))
        return tuple(sorted(int(x) for x in self.rng.choice(self.n_model, size=k, replace=False)))

    def _crossover(self, a: Subset, b: Subset) -> Subset:
        """Each gene from either parent at random."""
        ga, gb = self._genes(a), self._genes(b)
        child = np.where(self.rng.random(self.n_model) < 0.5, ga, gb)
        return tuple(int(i) for i in np.flatnonzero(child))

    def _mutate(self, a: Subset) -> Subset:
        """Permutation (swap a 1 and a 0: same size), addition (a 0 becomes 1), subtraction (a 1 becomes
        0), chosen by ``mutation_weights``; an operator that would leave the size bounds is skipped."""
        genes = self._genes(a)
        ones, zeros = np.flatnonzero(genes), np.flatnonzero(~genes)
        w = np.array(self.mutation_weights, dtype=float)
        if len(zeros) == 0 or len(ones) >= self.max_size:
            w[1] = 0.0
        if len(ones) <= self.min_size:
            w[2] = 0.0
        if len(zeros) == 0:
            w[0] = 0.0
        if w.sum() == 0:
            return a
        op = int(self.rng.choice(3, p=w / w.sum()))
        if op in (0, 2):
            genes[int(self.rng.choice(ones))] = False
        if op in (0, 1):
            genes[int(self.rng.choice(zeros))] = True
        return tuple(int(i) for i in np.flatnonzero(genes))

    def _genes(self, s: Subset) -> np.ndarray:
        g = np.zeros(self.n_model, dtype=bool)
        g[list(s)] = True
        return g

    def _valid(self, s: Subset) -> bool:
        return self.min_size <= len(s) <= self.max_size

    # ---------------------------------------------------------------- running
    def _offspring(self) -> list[Subset]:
        want = math.ceil(self.population_size / 3)  # (P + P/3) * 0.75 = P: die-out keeps the size
        existing = set(self.population)
        out: list[Subset] = []
        for _ in range(50 * want):
            if len(out) >= want:
                break
            if self.rng.random() < self.crossover_rate and len(self.population) >= 2:
                i, j = self.rng.choice(len(self.population), size=2, replace=False)
                child = self._crossover(self.population[i], self.population[j])
            else:
                child = self._mutate(self.population[int(self.rng.integers(len(self.population)))])
            if self._valid(child) and child not in existing:
                existing.add(child)
                out.append(child)
        return out

    def done(self) -> bool:
        return self.generation >= self.generations or self._budget.exhausted()

    def step(self) -> None:
        """One generation (generation 0 evaluates ``initial``, e.g. known-good subsets, topped up with random
        ones)."""
        if self.generation == 0 and not self.population:
            seen: set[Subset] = set(self.initial[: self.population_size])
            while len(seen) < self.population_size:
                seen.add(self._random())
            pop = self._budget.get(sorted(seen, key=lambda s: (len(s), s)))
            self.population = [r.markers for r in pop]
        else:
            kids = self._offspring()
            results = self._budget.get(kids)
            pool = [self._budget.cache[s] for s in self.population] + results
            pool.sort(key=lambda r: _rank_key(r, self.target))
            keep = max(1, len(pool) - round(self.die_out * len(pool)))
            self.population = [r.markers for r in pool[:keep]]
        self.archive |= {s for s in self.population if self._budget.cache[s].meets(self.target).any()}
        best = min((self._budget.cache[s] for s in self.population), key=lambda r: _rank_key(r, self.target))
        self.history.append({"generation": self.generation, "evaluations": self._budget.evaluations,
                             "archive": len(self.archive), "best": list(best.markers),
                             "best_fitness": round(best.fitness, 6)})
        self.generation += 1
        if self.checkpoint:
            _write_json(self.checkpoint, self.state_dict())
        if self.progress:
            self.progress(min(1.0, self.generation / max(1, self.generations)),
                          f"generation {self.generation}: {self._budget.evaluations} evaluated, "
                          f"{len(self.archive)} in the ensemble, best {list(best.markers)} "
                          f"{best.fitness:.4f}")

    def run(self) -> list[CandidateResult]:
        """Evolve until the generation or evaluation/time budget is spent; returns the ensemble."""
        while not self.done():
            self.step()
        return self.ensemble()

    def ensemble(self) -> list[CandidateResult]:
        """Archived solvers (reached the target at one marker at least), smallest first."""
        return sorted((self._budget.cache[s] for s in self.archive), key=lambda r: _rank_key(r, self.target))

    @property
    def results(self) -> dict[Subset, CandidateResult]:
        """Every candidate evaluated so far."""
        return dict(self._budget.cache)

    @property
    def evaluations(self) -> int:
        """Candidates evaluated so far, across resumed runs (what ``max_evaluations`` counts)."""
        return self._budget.evaluations

    # ---------------------------------------------------------------- checkpoints
    def state_dict(self) -> dict:
        """JSON-serialisable state: parameters, generator state, population, archive, every result."""
        return {
            "format": "mocaplabel-genetic-search", "version": self.VERSION,
            "params": {"n_model": self.n_model, "target": self.target.tolist(),
                       "population": self.population_size, "min_size": self.min_size,
                       "max_size": self.max_size, "init_sizes": list(self.init_sizes),
                       "crossover_rate": self.crossover_rate, "mutation_weights": list(self.mutation_weights),
                       "die_out": self.die_out, "generations": self.generations,
                       "max_evaluations": self.max_evaluations, "max_seconds": self.max_seconds,
                       "seed": self.seed, "initial": [list(x) for x in self.initial]},
            "generation": self.generation,
            "rng": self.rng.bit_generator.state,
            "population": [list(s) for s in self.population],
            "archive": sorted(list(s) for s in self.archive),
            "evaluations": self._budget.evaluations,
            "results": [r.to_dict() for r in self._budget.cache.values()],
            "history": self.history,
        }

    @classmethod
    def from_state(cls, state: dict, evaluate: Evaluator, *, checkpoint: str | Path | None = None,
                   progress: Progress | None = None, **overrides: object) -> GeneticSearch:
        """Resume a search; ``overrides`` may raise ``generations``/``max_evaluations``/``max_seconds``."""
        if state.get("format") != "mocaplabel-genetic-search" or state.get("version") != cls.VERSION:
            raise ValueError("not a genetic-search checkpoint of this version")
        p = dict(state["params"])
        p.update(overrides)
        p["init_sizes"] = tuple(p["init_sizes"])
        p["mutation_weights"] = tuple(p["mutation_weights"])
        n_model, target = p.pop("n_model"), p.pop("target")
        search = cls(n_model, target, evaluate, checkpoint=checkpoint, progress=progress, **p)
        search.rng.bit_generator.state = state["rng"]
        search.generation = int(state["generation"])
        search.population = [tuple(s) for s in state["population"]]
        search.archive = {tuple(s) for s in state["archive"]}
        search.history = list(state["history"])
        cache = {tuple(d["markers"]): CandidateResult.from_dict(d) for d in state["results"]}
        search._budget = _Budget(evaluate, search.max_evaluations, search.max_seconds, cache)
        search._budget.evaluations = int(state["evaluations"])
        return search

    @classmethod
    def resume(cls, path: str | Path, evaluate: Evaluator, **kw: object) -> GeneticSearch:
        return cls.from_state(json.loads(Path(path).read_text()), evaluate, checkpoint=path, **kw)


def _write_json(path: Path, doc: dict) -> None:
    """Atomic write: a kill mid-checkpoint leaves the previous checkpoint, never half a file."""
    write_bytes_atomically(path, json.dumps(doc).encode())


# --------------------------------------------------------------------------- ensemble assembly
def select_ensemble(results: Iterable[CandidateResult], target: float | Sequence[float], n_model: int, *,
                    per_marker: int = 3, floor: float = 0.0, max_solvers: int | None = None,
                    ) -> list[CandidateResult]:
    """Pick mined solvers so every marker has up to ``per_marker`` voters: per marker, those reaching
    its target first (smallest, then best rate: small solvers survive more occlusions), then the best
    remaining ones above ``floor`` so a marker no solver masters still gets votes the rules can weigh."""
    tau = _targets(target, n_model)
    pool = [r for r in results if r.error is None]
    chosen: dict[Subset, CandidateResult] = {}
    for m in range(n_model):
        have = [r for r in pool if m in r.markers]
        meeting = sorted((r for r in have if r.rate_of(m) >= tau[m]), key=lambda r: (r.size, -r.rate_of(m)))
        rest = sorted((r for r in have if floor <= r.rate_of(m) < tau[m]), key=lambda r: -r.rate_of(m))
        for r in (meeting + rest)[:per_marker]:
            chosen[r.markers] = r
    out = sorted(chosen.values(), key=lambda r: (r.size, -r.fitness, r.markers))
    return out[:max_solvers] if max_solvers else out


def assemble_model(full_model: LabellingModel, chosen: Sequence[CandidateResult], data: MiningData | dict,
                   settings: MiningSettings | dict | None = None, *, rules: LabellingRules | None = None,
                   remeasure_frames: int | None = None, progress: Progress | None = None) -> LabellingModel:
    """A :class:`LabellingModel`: ``full_model``'s full solver plus the ``chosen`` partial solvers.

    Solvers come from the results when they carry one (``keep_solver``), else they are refitted with the
    same settings (deterministic, so it is the solver that was measured). ``remeasure_frames`` measures
    the hit rates again on that many held-out clouds: resolving a 99.99 % target needs >> 10^4 answers.
    Hit rates stay those of held-out subjects: the partial solvers are never refitted on them.
    """
    from .model import LabellingModel, LabellingRules

    data = data if isinstance(data, MiningData) else MiningData.from_spec(data)
    if settings is None:
        settings = MiningSettings()
    elif isinstance(settings, dict):
        settings = MiningSettings.from_dict(settings)
    keep = MiningSettings(**{**settings.to_dict(), "keep_solver": True})
    measure_with = keep if remeasure_frames is None else MiningSettings(
        **{**keep.to_dict(), "n_frames": remeasure_frames, "seed": settings.seed + 1})
    solvers, rates = [full_model.solvers[0]], [full_model.hit_rates[0]]
    for i, r in enumerate(chosen):
        if r.solver is None:
            r = evaluate_candidate(r.markers, data, keep)
        solver = solver_from_dict(r.solver)
        hit = np.full(data.n_model, np.nan)
        if remeasure_frames is None:
            hit[list(r.markers)] = r.hit_rates
        else:
            correct, assigned, _, _ = measure(solver, data.clouds(measure_with), settings.decide_ratio)
            mk = list(r.markers)
            hit[mk] = (correct[mk] + 1.0) / (assigned[mk] + 2.0)
        solvers.append(solver)
        rates.append(hit)
        if progress:
            progress((i + 1) / len(chosen), f"partial solver {list(r.markers)}")
    rules = rules or LabellingRules()
    meta = dict(full_model.meta)
    meta["labelling_rules"] = rules.to_dict()
    meta["ensemble"] = {"partial_solvers": [list(r.markers) for r in chosen], "settings": settings.to_dict(),
                        "remeasure_frames": remeasure_frames,
                        "held_subjects": sorted({str(x) for x in (data.spec or {}).get("held_subjects", [])})}
    return LabellingModel(full_model.marker_model, solvers, rates, motion=full_model.motion,
                          decide_ratio=full_model.decide_ratio, min_votes=full_model.min_votes, meta=meta,
                          rules=rules)
