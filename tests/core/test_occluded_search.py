"""The occlusion search's batch shortcuts give the single-frame search's answers on real held-out frames."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from mocaplabel import model_io
from mocaplabel.corruption import corrupt
from mocaplabel.kernels import TRUNCATED_SOLUTIONS
from mocaplabel.occluded import solve_occluded, solve_occluded_many
from mocaplabel.training.occlusion import add_pair_classifiers
from tests.conftest import HELD_OUT_TRIALS, TRAIN_TRIALS, complete_frames


@pytest.fixture(scope="module")
def solver(small_model_path: Path):
    """The small model's full solver (a fresh copy) with the pair classifiers the occlusion mode adds."""
    model = model_io.load(small_model_path)
    frames, groups = complete_frames(TRAIN_TRIALS, 8)
    add_pair_classifiers(model.solvers[0], frames, groups)
    return model.solvers[0]


def test_batch_starting_from_the_previous_frames_count_matches_singlecomplete_frames(solver) -> None:
    """In a batch the search tries the previous frame's hidden count first; a mixed stream (counts going
    up and down, so that guess is too high, too low and right) gets exactly the labellings, counts and
    status of frames searched one by one, which deepen from the bottom."""
    held_out = complete_frames(HELD_OUT_TRIALS, 25)[0]
    rng = np.random.default_rng(21)
    clouds = [corrupt(held_out[i: i + 1], rng, n_occluded=k, n_ghosts=g)
              for i, (k, g) in enumerate([(3, 1), (1, 1), (1, 0), (4, 2), (2, 1), (4, 0), (0, 2), (3, 2),
                                          (3, 2), (1, 2), (5, 1), (2, 0)])]
    points = np.concatenate([c.points for c in clouds])
    offsets = np.concatenate([[0], np.cumsum([len(c.points) for c in clouds])]).astype(np.int64)
    sols, sup, nsol, best, _, status = solve_occluded_many(solver, points, offsets, 5, 64)
    hidden = []
    for f, c in enumerate(clouds):
        one = solve_occluded(solver, c.frame(0), max_hidden=5, max_solutions=64)
        assert best[f] == one.best and status[f] == one.status == 0
        assert nsol[f] == len(one.solutions)
        assert np.array_equal(sols[f, : nsol[f]], one.solutions)  # same count searched last: same order
        assert np.array_equal(sup[f, : nsol[f]], one.support)
        assert (sols[f, nsol[f]:] == -1).all()
        hidden.append(len(solver.order_) - one.best)
    steps = np.diff(hidden)
    assert (steps > 0).any() and (steps < 0).any() and (steps == 0).any()


def test_more_than_64_candidates_use_multiword_bitsets_alike(solver) -> None:
    """Clouds of 70+ candidates (two bitset words per domain): the pair table is the generic one bit
    for bit, and batch and single-frame searches agree (also on a frame with more labellings than kept)."""
    from mocaplabel.kernels import occlusion_tables, pair_compat, pair_table

    held_out = complete_frames(HELD_OUT_TRIALS, 50)[0][:3]
    rng = np.random.default_rng(5)
    clouds = []
    for i, f in enumerate(held_out):
        ghosts = rng.uniform(f.min(axis=0) - 300, f.max(axis=0) + 300, size=(55 + i, 3))
        c = np.concatenate([f[rng.permutation(15)[: 14 - i]], ghosts])
        clouds.append(c[rng.permutation(len(c))])
    kinds, idx, lo, hi, _ = solver.plan_
    t = occlusion_tables(solver.order_, kinds, idx, lo, hi, solver.n_model_)
    for c in clouds:
        m = len(c)
        compat = np.empty((solver.n_model_, solver.n_model_, m, 2), dtype=np.uint64)
        pair_table(c, *t[5:], compat, np.empty((6, m * m)), np.empty(2 * m * m, dtype=np.uint64))
        assert np.array_equal(compat, pair_compat(c, kinds, idx, lo, hi, solver.n_model_))
    points = np.concatenate(clouds)
    offsets = np.concatenate([[0], np.cumsum([len(c) for c in clouds])]).astype(np.int64)
    sols, _, nsol, best, _, status = solve_occluded_many(solver, points, offsets, 3, 32, 10**7)
    for f, c in enumerate(clouds):
        one = solve_occluded(solver, c, max_hidden=3, max_solutions=32, max_nodes=10**7)
        assert status[f] == one.status and best[f] == one.best > 0
        assert np.array_equal(sols[f, : nsol[f]], one.solutions)
    assert (status == 0).any() and (status & TRUNCATED_SOLUTIONS).any()  # both cases are exercised


def test_a_pinned_search_finds_the_free_searchs_labellings_that_agree_with_the_pins(solver) -> None:
    """Pinning markers to their true candidates (what trajectory voting knows once a channel is mapped)
    gives, per frame, exactly the free search's maximal labellings in which every pinned marker takes its
    candidate or is hidden and no other marker takes a pinned candidate; on real held-out frames with
    markers hidden and ghosts, from far fewer nodes."""
    from mocaplabel.kernels import TRUNCATED_NODES

    held_out = complete_frames(HELD_OUT_TRIALS, 25)[0]
    rng = np.random.default_rng(7)
    clouds = [corrupt(held_out[i: i + 1], rng, n_occluded=k, n_ghosts=g)
              for i, (k, g) in enumerate([(2, 2), (3, 2), (1, 2), (4, 2), (2, 1), (3, 2)])]
    points = np.concatenate([c.points for c in clouds])
    offsets = np.concatenate([[0], np.cumsum([len(c.points) for c in clouds])]).astype(np.int64)
    free = solve_occluded_many(solver, points, offsets, 5, 4096, 10**7)
    assert not (free[5] & TRUNCATED_NODES).any()
    n = solver.n_model_
    pins = np.full((len(clouds), n), -1, dtype=np.int64)
    for f, c in enumerate(clouds):
        present = np.flatnonzero(c.truth[0] >= 0)
        chosen = rng.choice(present, size=5, replace=False)
        pins[f, chosen] = c.truth[0, chosen]
    pinned = solve_occluded_many(solver, points, offsets, 5, 4096, 10**7, pins=pins)
    compared = 0
    for f in range(len(clouds)):
        assert pinned[5][f] == 0  # exhaustive
        got = {tuple(r) for r in pinned[0][f, : pinned[2][f]]}
        model_order = np.full((free[2][f], n), -1, dtype=np.int64)
        model_order[:, solver.order_] = free[0][f, : free[2][f]]
        on = pins[f] >= 0
        agree = ((model_order[:, on] == pins[f, on]) | (model_order[:, on] < 0)).all(axis=1)
        others = model_order[:, ~on]
        agree &= ~np.isin(others, pins[f, on]).any(axis=1)
        truth = tuple(clouds[f].truth[0][solver.order_])
        if truth in {tuple(r) for r in free[0][f, : free[2][f]]}:
            assert truth in got  # the true labelling survives pinning
        for r in got:  # every pinned labelling honours the pins
            lab = np.full(n, -1, dtype=np.int64)
            lab[solver.order_] = r
            assert ((lab[on] == pins[f, on]) | (lab[on] < 0)).all()
            assert not np.isin(lab[~on], pins[f, on]).any()
        if agree.any() and free[5][f] == 0:  # the free search's maximal count holds pinned labellings
            assert got == {tuple(r) for r in free[0][f, : free[2][f]][agree]}
            compared += 1
    assert compared >= 3
    assert pinned[4].sum() < free[4].sum()
