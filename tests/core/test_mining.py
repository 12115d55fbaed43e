"""Mining on real walkNorm trials: candidates fitted on four subjects (fewer do not generalise), measured on
a fifth."""

from __future__ import annotations

import json

import numpy as np
import pytest

from mocaplabel.mining import (
    CandidateResult,
    GeneticSearch,
    MiningData,
    MiningSettings,
    evaluate_candidate,
    greedy_bottom_up,
    greedy_top_down,
    select_ensemble,
)
from tests.conftest import walknorm_trial

FIT = ("walkNorm_NP1001a16.c3d", "walkNorm_NP1002a07.c3d", "walkNorm_NP1004a05.c3d", "walkNorm_NP1005a05.c3d")
HELD = ("walkNorm_NP1003a09.c3d",)
SETTINGS = MiningSettings(n_frames=400)
PELVIS_THIGH = (0, 1, 2, 3, 4)  # LASI RASI SACR LTHI RTHI


@pytest.fixture(scope="module")
def data() -> MiningData:
    from mocaplabel.dataset import labelled_frames
    from mocaplabel.markers import load_marker_model

    mm = load_marker_model("helen-hayes-15")
    trials = [walknorm_trial(f) for f in FIT + HELD]
    frames, groups = labelled_frames(trials, mm, 4)
    return MiningData.from_frames(frames, groups, ["NP1003"], mm.markers)


@pytest.fixture(scope="module")
def memo(data: MiningData):
    """A memoising evaluator (evaluate_candidate is pure, so caching is exact) that counts real fits."""
    cache: dict[tuple[int, ...], CandidateResult] = {}
    calls: list[tuple[int, ...]] = []

    def run(subsets):
        out = []
        for s in subsets:
            if s not in cache:
                calls.append(s)
                cache[s] = evaluate_candidate(s, data, SETTINGS)
            out.append(cache[s])
        return out

    run.calls = calls
    run.cache = cache
    return run


def test_candidate_is_pure_json_and_bigger_subsets_hit_more(data: MiningData, memo) -> None:
    small, big = memo([(0, 1), (0, 1, 2, 3)])
    again = evaluate_candidate([3, 2, 1, 0], data, SETTINGS.to_dict())  # order and dict settings don't matter
    assert again.hit_rates == big.hit_rates and again.assigned == big.assigned
    assert CandidateResult.from_dict(json.loads(json.dumps(big.to_dict()))) == big
    assert big.error is None and big.classifiers > 0
    # two pelvis markers in a cloud of 13 with ghosts are a coin toss; pelvis + a thigh is not
    assert small.rate_of(0) < 0.7 < big.rate_of(0)
    # "none" is an answer: with 4 of 15 markers hidden the 4-marker solver cannot answer every frame
    assert 0.0 < big.answered < 0.9
    assert max(big.assigned) < SETTINGS.n_frames


def test_candidate_too_small_says_why(data: MiningData) -> None:
    r = evaluate_candidate((5,), data, SETTINGS)
    assert r.error and "2 markers" in r.error and r.fitness == 0.0


def test_genetic_search_resume_equals_uninterrupted(memo, tmp_path) -> None:
    kw = dict(population=4, min_size=3, max_size=5, init_sizes=(3, 5), generations=4, max_evaluations=9,
              seed=3)
    whole = GeneticSearch(15, 0.9, memo, **kw)
    whole.run()

    ckpt = tmp_path / "ga.json"
    part = GeneticSearch(15, 0.9, memo, checkpoint=ckpt, **kw)
    part.step()
    part.step()
    resumed = GeneticSearch.resume(ckpt, memo)
    assert resumed.generation == 2
    resumed.run()
    assert resumed.population == whole.population
    assert resumed.history == whole.history
    assert [r.markers for r in resumed.ensemble()] == [r.markers for r in whole.ensemble()]
    assert whole._budget.evaluations <= 9
    # survivors that reach the target are the ensemble; every member meets it on one marker at least
    assert all(max(r.hit_rates) >= 0.9 for r in whole.ensemble())
    assert all(3 <= len(s) <= 5 for s in whole.population)


def test_greedy_searches_respect_target_and_budget(memo) -> None:
    up = greedy_bottom_up(15, 0.95, memo, start_size=4, beam=2, max_evaluations=4)
    assert all(r.fitness >= 0.95 for r in up)
    down = greedy_top_down(15, 0.95, memo, start=PELVIS_THIGH, max_evaluations=8)
    assert down, "pelvis + thighs must leave a subset that still reaches 95 %"
    for r in down:
        assert set(r.markers) <= set(PELVIS_THIGH) and r.fitness >= 0.95
    chosen = select_ensemble(list(memo.cache.values()), 0.95, 15, per_marker=2)
    assert chosen and all(r.error is None for r in chosen)


def test_checkpoint_is_json(memo, tmp_path) -> None:
    ga = GeneticSearch(15, 0.9, memo, population=4, min_size=3, max_size=5, init_sizes=(3, 5),
                       generations=1, seed=3, checkpoint=tmp_path / "c.json")
    ga.run()
    state = json.loads((tmp_path / "c.json").read_text())
    assert state["generation"] == 1 and len(state["population"]) == 4
    assert np.isfinite([r["hit_rates"][0] for r in state["results"]]).all()
