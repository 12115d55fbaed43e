"""Bounds on the parameters of training and mining jobs, checked before a job is queued (REST: 422) and
again by the worker (a job submitted any other way fails at once instead of running for hours).

Unbounded parameters were a denial of service: ``mining_rounds: 100000`` or ten million negatives made one
job hold a worker for its whole 6 h limit and grow to gigabytes. Each bound is several times what any
shipped preset or benchmark uses (``TrainConfig()``: 20,000 negatives, 10 mining rounds; the thesis runs
fit the same bounds), so no real training is refused:

==========================================  =========================  ===============
parameter                                   where                      allowed
==========================================  =========================  ===============
files, holdout_files                        train, mine                at most 200
trial_ids, holdout_trial_ids                train                      at most 1,000
n_negatives, prefix_negatives               solver                     1 .. 200,000
max_per_kind                                solver                     1 .. 5,000
max_classifiers                             solver                     1 .. 2,000
mining_rounds                               solver                     0 .. 50
mining_frames, hit_rate_frames, n_frames    solver, config, mining     0 .. 20,000
mining_ghosts, mining_occlusions, ghosts,   solver, config, mining     0 .. 10
occlusions, hit_rate_*occlusions/ghosts
prefix_levels                               solver                     0 .. 20
max_solutions                               solver                     1 .. 256
max_nodes                                   solver, occlusion_mining   1 .. 5,000,000
step, held_step                             config, mine               1 .. 100
rounds                                      occlusion_mining           0 .. 20
max_negatives                               occlusion_mining           1 .. 100,000
max_hidden                                  occlusion_mining           0 .. 10
population                                  mine                       2 .. 200
generations                                 mine                       1 .. 10,000
max_evaluations                             mine                       1 .. 10,000; without it,
                                                                       population x generations
                                                                       at most 10,000
partial_subsets                             config                     at most 64
==========================================  =========================  ===============

Keys a solver, a training config or the mining settings do not know are refused too (they would fail
deep inside the worker with a TypeError).
"""

from __future__ import annotations

import dataclasses
import inspect
import math
from typing import Any

from mocaplabel.errors import MocapError

_LISTS = {"files": 200, "holdout_files": 200, "trial_ids": 1000, "holdout_trial_ids": 1000}
_SOLVER = {
    "n_negatives": (1, 200_000), "prefix_negatives": (0, 200_000), "max_per_kind": (1, 5000),
    "max_classifiers": (1, 2000), "mining_rounds": (0, 50), "mining_frames": (0, 20_000),
    "mining_ghosts": (0, 10), "mining_occlusions": (0, 10), "prefix_levels": (0, 20),
    "max_solutions": (1, 256), "max_nodes": (1, 5_000_000),
}  # fmt: skip
_CONFIG = {
    "step": (1, 100), "hit_rate_frames": (0, 20_000), "hit_rate_occlusions": (0, 10),
    "partial_hit_rate_occlusions": (0, 10), "hit_rate_ghosts": (0, 10), "decide_ratio": (0.0, 1.0),
}  # fmt: skip
_OCCLUSION_MINING = {
    "rounds": (0, 20), "n_frames": (0, 20_000), "ghosts": (0, 10), "max_hidden": (0, 10),
    "max_nodes": (1, 5_000_000), "max_negatives": (1, 100_000),
}  # fmt: skip
_MINING_SETTINGS = {
    "n_frames": (1, 20_000), "occlusions": (0, 10), "ghosts": (0, 10), "mining_occlusions": (0, 10),
}  # fmt: skip
_MINE = {"population": (2, 200), "generations": (1, 10_000), "max_evaluations": (1, 10_000),
         "step": (1, 100), "held_step": (1, 100), "per_marker": (1, 50)}  # fmt: skip
MAX_PARTIAL_SUBSETS = 64


class JobParamsError(MocapError):
    """Job parameters outside their documented bounds; ``errors`` lists each as {loc, msg}."""

    def __init__(self, errors: list[dict[str, str]]) -> None:
        self.errors = errors
        super().__init__("; ".join(f"{e['loc']}: {e['msg']}" for e in errors[:5]))


def _solver_keys() -> set[str]:
    from mocaplabel.solver import Solver

    return {n for n in inspect.signature(Solver.__init__).parameters if n not in ("self", "markers")}


def _fields(cls: type) -> set[str]:
    return {f.name for f in dataclasses.fields(cls)}


class _Check:
    def __init__(self) -> None:
        self.errors: list[dict[str, str]] = []

    def fail(self, loc: str, msg: str) -> None:
        self.errors.append({"loc": loc, "msg": msg})

    def numbers(self, doc: Any, bounds: dict[str, tuple[float, float]], loc: str) -> None:
        for key, (lo, hi) in bounds.items():
            if not isinstance(doc, dict) or key not in doc or doc[key] is None:
                continue
            value = doc[key]
            where = f"{loc}{key}"
            if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
                self.fail(where, f"must be a number from {lo} to {hi}")
            elif not lo <= value <= hi:
                self.fail(where, f"must be from {lo} to {hi} (got {value})")

    def known(self, doc: Any, allowed: set[str], loc: str) -> bool:
        if not isinstance(doc, dict):
            self.fail(loc.rstrip("."), "must be an object")
            return False
        for key in sorted(set(doc) - allowed):
            self.fail(f"{loc}{key}", "unknown parameter")
        return True

    def solver(self, doc: Any, loc: str) -> None:
        if doc is not None and self.known(doc, _solver_keys(), loc):
            self.numbers(doc, _SOLVER, loc)


def check_params(kind: str, params: dict) -> None:
    """Raise JobParamsError when ``params`` of a ``train``/``mine`` job (``retrain`` takes none of its
    own) exceed the documented bounds. Other kinds are not checked here."""
    c = _Check()
    for key, most in _LISTS.items():
        value = params.get(key)
        if value is not None and (not isinstance(value, list) or len(value) > most):
            c.fail(key, f"must be a list of at most {most} names")
    if kind in ("train", "retrain"):
        config = params.get("config")
        if config is not None and config not in ("fast", "default"):
            from mocaplabel.training import TrainConfig

            if c.known(config, _fields(TrainConfig), "config."):
                c.numbers(config, _CONFIG, "config.")
                c.solver(config.get("solver"), "config.solver.")
                c.solver(config.get("partial_solver"), "config.partial_solver.")
                subsets = config.get("partial_subsets")
                most = MAX_PARTIAL_SUBSETS
                if subsets is not None and (not isinstance(subsets, list) or len(subsets) > most):
                    c.fail("config.partial_subsets", f"must be a list of at most {most} subsets")
                mining = config.get("occlusion_mining")
                if mining is not None and c.known(mining, _mine_occluded_keys(), "config.occlusion_mining."):
                    c.numbers(mining, _OCCLUSION_MINING, "config.occlusion_mining.")
    elif kind == "mine":
        before = len(c.errors)
        c.numbers(params, _MINE, "")
        if len(c.errors) == before and params.get("max_evaluations") is None:
            # the search's cost is its evaluations: generations may be large when max_evaluations ends it
            population, generations = params.get("population", 12), params.get("generations", 20)
            if population * generations > _MINE["max_evaluations"][1]:
                c.fail("max_evaluations", f"population x generations is {population * generations}; give "
                       f"max_evaluations (at most {_MINE['max_evaluations'][1]}) or fewer generations")
        settings = params.get("settings")
        if settings is not None:
            from mocaplabel.mining import MiningSettings

            if c.known(settings, _fields(MiningSettings), "settings."):
                c.numbers(settings, _MINING_SETTINGS, "settings.")
                c.solver(settings.get("solver"), "settings.solver.")
    if c.errors:
        raise JobParamsError(c.errors)


def _mine_occluded_keys() -> set[str]:
    from mocaplabel.training.occlusion import mine_occluded

    params = inspect.signature(mine_occluded).parameters
    return {n for n, p in params.items()
            if p.kind is inspect.Parameter.KEYWORD_ONLY and n not in ("progress", "extra")}
