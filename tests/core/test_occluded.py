"""Occlusion-tolerant full-solver search on real held-out frames with markers hidden."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from mocaplabel import model_io
from mocaplabel.corruption import corrupt
from mocaplabel.kernels import TRUNCATED_NODES
from mocaplabel.labelling import Labeller, LabellingOptions
from mocaplabel.model import LabellingRules
from mocaplabel.occluded import decide_occluded, solve_occluded
from mocaplabel.training.occlusion import add_pair_classifiers
from tests.conftest import HELD_OUT_TRIALS, TRAIN_TRIALS, complete_frames, data_path

LTOE = 13


@pytest.fixture(scope="module")
def occ_model(small_model_path: Path):
    """The small model (a fresh copy: the session one is shared) with pair classifiers, occlusion on."""
    model = model_io.load(small_model_path)
    frames, groups = complete_frames(TRAIN_TRIALS, 8)
    assert add_pair_classifiers(model.solvers[0], frames, groups) > 50
    model.rules = LabellingRules(occlusion_search=True)
    model.meta["labelling_rules"] = model.rules.to_dict()
    return model


@pytest.fixture(scope="module")
def held_out() -> np.ndarray:
    return complete_frames(HELD_OUT_TRIALS, 25)[0]


def test_hidden_markers_are_found_hidden_and_the_rest_recovered(occ_model, held_out) -> None:
    solver = occ_model.solvers[0]
    clouds = corrupt(held_out, np.random.default_rng(1), n_occluded=2)
    right = wrong = present = found = 0
    for f in range(clouds.n_frames):
        res = solve_occluded(solver, clouds.frame(f), max_hidden=4, max_solutions=32)
        assert res.status == 0 and res.best <= 13  # 13 candidates
        truth = clouds.truth[f]
        found += any(np.array_equal(s, truth[solver.order_]) for s in res.solutions)
        a, support = decide_occluded(solver, res.solutions, res.support, res.status)
        right += int(((a >= 0) & (a == truth)).sum())
        wrong += int(((a >= 0) & (a != truth)).sum())
        present += int((truth >= 0).sum())
        assert (support[a >= 0] > 0).all() and (support[a < 0] == 0).all()
    # a small model (8 subjects, fast settings): its strict intervals reject some unseen frames' truth
    assert found / clouds.n_frames >= 0.8
    assert wrong <= 0.01 * (right + wrong)
    assert right / present >= 0.7


def test_a_hidden_marker_says_none_rather_than_taking_a_near_ghost(occ_model, held_out) -> None:
    """LTOE hidden, a ghost 60 mm from the heel marker (what a wrong 2D match makes): the ghost is not
    a toe, so LTOE stays hidden and the ghost unassigned."""
    solver = occ_model.solvers[0]
    rng = np.random.default_rng(2)
    taken = 0
    for frame in held_out:
        keep = np.delete(np.arange(15), LTOE)
        d = rng.normal(size=3)
        ghost = frame[11] + 60.0 * d / np.linalg.norm(d)  # LHEE + 60 mm
        cloud = np.concatenate([frame[keep], ghost[None]])
        res = solve_occluded(solver, cloud, max_hidden=3)
        a, _ = decide_occluded(solver, res.solutions, res.support, res.status)
        taken += int(a[LTOE] == len(keep))
        on = np.flatnonzero(a >= 0)
        assert np.allclose(cloud[a[on]], frame[on])  # whatever is assigned is right
    assert taken <= len(held_out) * 0.05


def test_max_hidden_and_node_budget_are_respected(occ_model, held_out) -> None:
    solver = occ_model.solvers[0]
    cloud = np.delete(held_out[0], [2, 7, 12], axis=0)  # three markers missing
    res = solve_occluded(solver, cloud, max_hidden=2)
    assert len(res.solutions) == 0 and res.best == -1 and res.status == 0
    res = solve_occluded(solver, cloud, max_hidden=3)
    assert res.best == 12 and len(res.solutions) >= 1
    assert ((res.solutions < 0).sum(axis=1) == 3).all()
    cut = solve_occluded(solver, cloud, max_hidden=3, max_nodes=20)
    assert cut.status & TRUNCATED_NODES and cut.nodes <= 20 + len(cloud) + 1
    a, _ = decide_occluded(solver, cut.solutions, cut.support, cut.status)
    assert (a == -1).all()  # a search cut short is not trusted
    empty = solve_occluded(solver, np.zeros((0, 3)), max_hidden=15)  # no candidate at all
    assert len(empty.solutions) == 0 and empty.best == -1


def test_model_labels_occluded_frames_and_round_trips(occ_model, small_model_path: Path, held_out,
                                                      tmp_path: Path) -> None:
    old = model_io.load(small_model_path)  # written without the occlusion fields: loads with them off
    assert old.rules.occlusion_search is False
    path = tmp_path / "occ.model"
    model_io.save(occ_model, path)
    again = model_io.load(path)
    assert again.rules == occ_model.rules and again.rules.occlusion_search
    assert model_io.dumps(again) == model_io.dumps(occ_model)
    clouds = corrupt(held_out[:8], np.random.default_rng(3), n_occluded=3, n_ghosts=1)
    labeller = Labeller(again)
    batch, conf = labeller.label_frames(clouds.points, clouds.offsets)
    for f in range(clouds.n_frames):
        one = labeller.label_frame(clouds.frame(f), vertical_axis=2)
        assert np.array_equal(one.assignment, batch[f])
    assert (batch >= 0).mean() > 0.3 and ((batch < 0) | (conf > 0)).all()
    off, _ = Labeller(dataclasses.replace(again, rules=LabellingRules())).label_frames(clouds.points,
                                                                                    clouds.offsets)
    assert (off >= 0).sum() < (batch >= 0).sum()  # without it, the full solver alone finds ~nothing
    # the target hit rate governs this mode too: markers below it are left unassigned, in both paths
    rate = np.nan_to_num(again.hit_rates[0])
    target = float(np.median(rate))
    assert (rate < target).any() and ((batch[:, rate < target]) >= 0).any()  # the check can bite
    strict = Labeller(again, LabellingOptions(rules={"min_hit_rate": target}))
    high, _ = strict.label_frames(clouds.points, clouds.offsets)
    assert not (high[:, rate < target] >= 0).any()
    assert np.array_equal(high[:, rate >= target], batch[:, rate >= target])
    assert np.array_equal(strict.label_frame(clouds.frame(0), vertical_axis=2).assignment, high[0])


def test_typicality_ratio_prefers_the_plausible_labelling(occ_model, held_out) -> None:
    """Two maximal labellings that disagree on the knees: the safe rule leaves both knees occluded; the
    ratio rule keeps the typical one (the true knees) when it is clearly more typical."""
    solver = occ_model.solvers[0]
    frame = held_out[3]
    keep = np.delete(np.arange(15), [LTOE])
    cloud = frame[keep]
    truth = np.full(15, -1)
    truth[keep] = np.arange(len(keep))
    swapped = truth.copy()
    swapped[[5, 6]] = truth[[6, 5]]  # LKNE <-> RKNE
    sols = np.stack([swapped, truth])[:, solver.order_]
    support = np.ones_like(sols)
    safe, _ = decide_occluded(solver, sols, support, 0)
    assert safe[5] == safe[6] == -1 and safe[0] == truth[0]
    chosen, _ = decide_occluded(solver, sols, support, 0, cloud=cloud, ratio=0.1)
    assert np.array_equal(chosen, truth)


def test_train_cli_builds_an_occlusion_model(tmp_path: Path, held_out) -> None:
    """`mocaplabel train --occlusion-search`: pair classifiers, occlusion mining and the rules ride in
    the model file, and the model labels occluded frames with them."""
    import subprocess
    import sys

    files = [str(data_path("gait-walknorm", n)) for n in TRAIN_TRIALS[:4]]
    out = tmp_path / "occ.model"
    res = subprocess.run([sys.executable, "-m", "apps.cli", "train", "--fast", "--occlusion-search",
                          "--no-register", *files, "-o", str(out)], capture_output=True, text=True,
                         timeout=600)
    assert res.returncode == 0, res.stderr
    model = model_io.load(out)
    assert model.rules.occlusion_search and model.rules.occlusion_ratio == 0.1
    mining = model.meta["occlusion_mining"]
    assert mining["pair_classifiers"] > 50 and mining["rounds"]
    # fitted; on by default once a subject prior fits too (the best measured configuration: trials against
    # their own person, single frames against any person)
    assert model.verifier is not None
    assert model.rules.verify_markers == model.rules.adapt_subject == (model.subject_prior is not None)
    # the full solver's hit rates are the occlusion search's own, measured with markers hidden and ghosts
    assert "occlusion search" in model.meta["training"]["hit_rates"]
    assert np.isfinite(model.hit_rates[0]).all() and (model.hit_rates[0] < 1).all()
    assert np.ptp(model.hit_rates[0]) > 0  # measured with markers hidden: they differ marker by marker
    clouds = corrupt(held_out[:6], np.random.default_rng(4), n_occluded=2)
    labels, _ = Labeller(model).label_frames(clouds.points, clouds.offsets)
    assert (labels >= 0).sum() > 0


def test_subject_specificity_flags_placement_signatures() -> None:
    """A feature nearly constant within each person but different between people (a marker placement)
    scores high; one that varies within each person as much as between them scores low."""
    from mocaplabel.training.occlusion import subject_specificity

    rng = np.random.default_rng(5)
    groups = np.repeat(np.arange(10), 50)
    signature = rng.normal(size=10)[groups] + 0.05 * rng.normal(size=500)
    motion = rng.normal(size=500)
    spec = subject_specificity(np.stack([signature, motion], axis=1), groups)
    assert spec[0] > 5.0 > 1.0 > spec[1]


def test_eval_cli_measures_the_occlusion_search(occ_model, tmp_path: Path) -> None:
    """`mocaplabel eval --occlusion-search --min-margin`: the rules reach the protocol and the report."""
    import json
    import subprocess
    import sys

    path = tmp_path / "occ.model"
    model_io.save(occ_model, path)
    out = tmp_path / "r.json"
    res = subprocess.run([sys.executable, "-m", "apps.cli", "eval",
                          str(data_path("gait-walknorm", HELD_OUT_TRIALS[0])), "--model", str(path),
                          "--frames", "40", "--occlusions", "2", "--min-margin", "0.02",
                          "--occlusion-ratio", "0.1", "--json", str(out)], capture_output=True, text=True,
                         timeout=600)
    assert res.returncode == 0, res.stderr
    report = json.loads(out.read_text())
    assert report["rules"]["occlusion_search"] and report["rules"]["min_margin"] == 0.02
    assert report["total"]["assigned"] > 0 and report["rates"]["fa"] < 0.05
    # a threshold the rules refuse in a model file is refused here too: one line, exit code 2
    for bad in (("--min-margin", "-1"), ("--occlusion-ratio", "nan")):
        res = subprocess.run([sys.executable, "-m", "apps.cli", "eval",
                              str(data_path("gait-walknorm", HELD_OUT_TRIALS[0])), "--model", str(path),
                              "--frames", "5", *bad], capture_output=True, text=True, timeout=600)
        assert res.returncode == 2 and "Traceback" not in res.stderr
        assert bad[0][2:].replace("-", "_") in res.stderr and len(res.stderr.strip().splitlines()) == 1


def _reference_labellings(solver, cloud: np.ndarray, max_hidden: int) -> tuple[set, int]:
    """The maximal labellings by the definition, as plainly as possible: markers in the solver's order
    take a free candidate or stay hidden; every weak classifier whose markers are all assigned must
    accept (two-marker kinds reading one marker twice are never checked by the search, nor here); the
    smallest hidden count with any labelling wins. Returns (labellings as tuples, hidden count)."""
    from mocaplabel.kernels import feature_value

    kinds, idx, lo, hi, ptr = solver.plan_
    order, n, m = solver.order_, len(solver.order_), len(cloud)
    assign = np.full(solver.n_model_, -1, dtype=np.int64)
    never = np.isin(kinds, (2, 4, 7, 17)) & (idx[:, 0] == idx[:, 1])
    checked = [[j for j in range(ptr[lv], ptr[lv + 1]) if not never[j]] for lv in range(n)]

    def accepts(level: int) -> bool:
        for j in checked[level]:
            a = assign[idx[j]]
            if (a >= 0).all():
                v = feature_value(int(kinds[j]), cloud, int(a[0]), int(a[1]), int(a[2]), int(a[3]))
                if not (lo[j] < v < hi[j]):
                    return False
        return True

    def walk(level: int, hidden: int, h: int, out: set) -> None:
        if level == n:
            out.add(tuple(assign[order]))
            return
        mk = order[level]
        taken = set(assign[assign >= 0].tolist())
        for c in [*range(m), -1]:
            if (c >= 0 and c in taken) or (c < 0 and hidden == h):
                continue
            assign[mk] = c
            if c < 0 or accepts(level):
                walk(level + 1, hidden + (c < 0), h, out)
            assign[mk] = -1

    for h in range(max(n - m, 0), max_hidden + 1):
        found: set = set()
        walk(0, 0, h, found)
        if found:
            return found, h
    return set(), -1


def test_search_finds_exactly_the_maximal_labellings_of_the_definition(occ_model, held_out) -> None:
    """The occlusion search (pair table, most-constrained-first order, bounds, pairwise consistency once
    at most one more marker may be hidden) against the plain definition on real held-out frames with
    markers hidden and ghosts added: the same labellings, the same count, each labelling's support by
    its definition, and batch and single-frame calls agree."""
    from mocaplabel.kernels import _leaf_support
    from mocaplabel.occluded import solve_occluded_many

    solver = occ_model.solvers[0]
    n = len(solver.order_)
    for seed, (k, g) in enumerate([(2, 1), (3, 1), (1, 2)]):
        clouds = corrupt(held_out[seed * 7: seed * 7 + 3], np.random.default_rng(10 + seed), n_occluded=k,
                         n_ghosts=g)
        sols, sup, nsol, best, _, status = solve_occluded_many(solver, clouds.points, clouds.offsets, 4, 64)
        for f in range(clouds.n_frames):
            cloud = clouds.frame(f)
            want, h = _reference_labellings(solver, cloud, 4)
            assert status[f] == 0
            got = {tuple(s) for s in sols[f, : nsol[f]]}
            assert got == want and nsol[f] == len(want)
            assert best[f] == (n - h if want else -1)
            one = solve_occluded(solver, cloud, max_hidden=4, max_solutions=64)
            assert {tuple(s) for s in one.solutions} == want
            assert np.array_equal(one.support, sup[f, : nsol[f]])
            for s, got_support in zip(sols[f, : nsol[f]], sup[f, : nsol[f]], strict=True):
                assign = np.full(solver.n_model_, -1, dtype=np.int64)  # support by its definition
                assign[solver.order_] = s
                expect = np.zeros(n, dtype=np.int64)
                _leaf_support(assign, solver.order_, solver.plan_[1], expect)
                assert np.array_equal(got_support, expect)


def test_pair_table_matches_the_generic_one(occ_model, held_out) -> None:
    """The specialised two-marker table (candidate-pair matrices, sorted distances) is the generic
    feature_value table bit for bit."""
    from mocaplabel.kernels import occlusion_tables, pair_compat, pair_table

    solver = occ_model.solvers[0]
    kinds, idx, lo, hi, _ = solver.plan_
    t = occlusion_tables(solver.order_, kinds, idx, lo, hi, solver.n_model_)
    clouds = corrupt(held_out[:20], np.random.default_rng(7), n_occluded=3, n_ghosts=3)
    for f in range(clouds.n_frames):
        cloud = clouds.frame(f)
        m = len(cloud)
        compat = np.empty((solver.n_model_, solver.n_model_, m, 1), dtype=np.uint64)
        pair_table(cloud, *t[5:], compat, np.empty((6, m * m)), np.empty(2 * m * m, dtype=np.uint64))
        assert np.array_equal(compat, pair_compat(cloud, kinds, idx, lo, hi, solver.n_model_))


def test_batched_typicality_and_decisions_are_the_per_frame_ones(occ_model, held_out) -> None:
    """label_occluded_many decides all frames in one compiled pass; its typicality scores are numpy's
    typicality bit for bit and its answers decide_occluded's, frame by frame (ratio and support rules)."""
    from mocaplabel.occluded import label_occluded_many, solve_occluded_many, typicality, typicality_many

    solver = occ_model.solvers[0]
    clouds = corrupt(held_out[:40], np.random.default_rng(8), n_occluded=3, n_ghosts=2)
    sols, sup, nsol, _, _, status = solve_occluded_many(solver, clouds.points, clouds.offsets, 4, 8, 20_000)
    frames = np.flatnonzero(nsol > 1)
    assert len(frames) >= 5 and (status != 0).any()  # ties, truncation and several labellings all occur
    scores = typicality_many(solver, clouds.points, clouds.offsets, sols, nsol, frames, chunk=7)
    start = np.cumsum(nsol[frames]) - nsol[frames]
    for f, s in zip(frames, start, strict=True):
        want = typicality(solver, clouds.frame(f), sols[f, : nsol[f]])
        assert np.array_equal(scores[s: s + nsol[f]], want, equal_nan=True)
    for ratio, min_support, trust in [(0.1, 0, False), (0.0, 60, False), (0.3, 0, True)]:
        a, s = label_occluded_many(solver, clouds.points, clouds.offsets, max_hidden=4, max_solutions=8,
                                   max_nodes=20_000, min_support=min_support, trust_truncated=trust,
                                   ratio=ratio)
        for f in range(clouds.n_frames):
            k = nsol[f]
            want_a, want_s = decide_occluded(solver, sols[f, :k], sup[f, :k], int(status[f]), min_support,
                                             trust, clouds.frame(f), ratio)
            assert np.array_equal(a[f], want_a) and np.array_equal(s[f], want_s)


def test_hit_rates_under_occlusion_count_what_the_search_gets_right(occ_model, held_out) -> None:
    """measure_occluded_hit_rates is correct / assigned of the model's own occlusion labelling (Laplace-
    smoothed), counted independently here on the same clouds; more hidden markers, lower rates."""
    from mocaplabel.training import measure_occluded_hit_rates

    rates = {}
    for k in (1, 4):
        rates[k] = measure_occluded_hit_rates(occ_model, held_out, np.random.default_rng(7), n_frames=60,
                                              occlusions=(k,))
        rng = np.random.default_rng(7)
        pick = rng.choice(len(held_out), size=min(60, len(held_out)), replace=False)
        clouds = corrupt(held_out[pick], rng, n_occluded=k, n_ghosts=2)
        a, _ = Labeller(occ_model).label_frames(clouds.points, clouds.offsets)
        on = a >= 0
        expect = ((on & (a == clouds.truth)).sum(axis=0) + 1.0) / (on.sum(axis=0) + 2.0)
        assert np.allclose(rates[k], expect)
    assert rates[4].mean() < rates[1].mean()
