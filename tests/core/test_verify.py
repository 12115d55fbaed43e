"""Per-marker verification (mocaplabel.verify) on real held-out walkNorm frames."""

from __future__ import annotations

import dataclasses
import hashlib
import json
from pathlib import Path

import numpy as np
import pytest

from mocaplabel import model_io
from mocaplabel.corruption import corrupt
from mocaplabel.errors import ModelFormatError
from mocaplabel.labelling import Labeller, LabellingOptions
from mocaplabel.model import LabellingRules
from mocaplabel.training.occlusion import add_pair_classifiers
from mocaplabel.verify import Verifier, fit_verifier, marker_deviations, verify_assignment
from tests.conftest import HELD_OUT_TRIALS, TRAIN_TRIALS, complete_frames, data_path

# The small test model (8 subjects, fast settings, pairs but no occlusion mining) sits about 1.5 higher on
# this scale than the benchmark's mined one (chosen there on validation subjects: -4.5): at -3 it keeps
# 95 % of the correct markers of complete held-out frames and rejects 93 % of near ghosts.
THRESHOLD = -3.0


@pytest.fixture(scope="module")
def model(small_model_path: Path):
    """The small model (fresh copy) with pair classifiers, a verifier fitted on its training subjects and
    the occlusion search with verification on."""
    m = model_io.load(small_model_path)
    frames, groups = complete_frames(TRAIN_TRIALS, 4)
    add_pair_classifiers(m.solvers[0], frames, groups)
    m.verifier = fit_verifier(m.solvers[0], frames, groups)
    m.rules = LabellingRules(occlusion_search=True, occlusion_ratio=0.1, verify_markers=True,
                             max_deviation=THRESHOLD)
    m.meta["labelling_rules"] = m.rules.to_dict()
    return m


@pytest.fixture(scope="module")
def held_out() -> np.ndarray:
    return complete_frames(HELD_OUT_TRIALS, 10)[0]


def test_correct_markers_of_unseen_people_fit(model, held_out) -> None:
    """Complete held-out frames labelled correctly: nearly every marker stays (a new person's
    proportions are not mistaken for a wrong point)."""
    s = model.solvers[0]
    truth = np.arange(15)
    kept = total = 0
    for frame in held_out:
        a = verify_assignment(model.verifier, s, frame, truth.copy(), THRESHOLD)
        kept += int((a >= 0).sum())
        total += 15
        assert ((a == truth) | (a == -1)).all()
    assert kept >= 0.92 * total


def test_a_ghost_near_a_hidden_markers_place_is_rejected(model, held_out) -> None:
    """One marker hidden and a ghost 75 mm from where it really is (the median of the search's wrong
    ghost assignments) given to it: the ghost is dropped. The rule drops every marker above the threshold
    at once, so some of the ghost's neighbours go too (about a quarter here; dropping the worst and
    recomputing, or re-admitting, kept more of them but let more wrong ones through on validation)."""
    s = model.solvers[0]
    rng = np.random.default_rng(7)
    rejected = trials = others_kept = others = worse = 0
    for frame in held_out:
        for m in rng.choice(15, size=3, replace=False):
            d = rng.normal(size=3)
            cloud = frame.copy()
            cloud[m] = frame[m] + 75.0 * d / np.linalg.norm(d)
            dev = marker_deviations(model.verifier, s, cloud, np.arange(15))
            true_dev = marker_deviations(model.verifier, s, frame, np.arange(15))[m]
            worse += int(dev[m] > true_dev)
            rejected += int(dev[m] > THRESHOLD)
            trials += 1
            a = verify_assignment(model.verifier, s, cloud, np.arange(15), THRESHOLD)
            others_kept += int((np.delete(a, m) >= 0).sum())
            others += 14
    assert worse >= 0.95 * trials  # the ghost fits worse than the marker it replaces
    assert rejected >= 0.9 * trials
    assert others_kept >= 0.65 * others


def test_verification_cuts_false_assignments_of_the_occlusion_search(model, held_out) -> None:
    """Held-out frames, 3 hidden + 2 ghosts, through label_frames: the rule leaves fewer wrong markers.
    It drops markers, and where the search found several maximal labellings of which only some pass
    the check, it takes the markers those agree on: a marker it labels differently from the search's
    own decision (the safe rule, or the most typical labelling) gets a candidate one of the frame's
    maximal labellings gives it."""
    from mocaplabel.occluded import occluded_labellings

    clouds = corrupt(held_out, np.random.default_rng(8), n_occluded=3, n_ghosts=2)
    off = Labeller(model, LabellingOptions(rules={"verify_markers": False}, adapt_subject=False))
    a_off, _ = off.label_frames(clouds.points, clouds.offsets)
    on = Labeller(model, LabellingOptions(adapt_subject=False))
    a_on, conf = on.label_frames(clouds.points, clouds.offsets)
    _, alternatives = occluded_labellings(model.solvers[0], clouds.points, clouds.offsets, model.rules)
    added = (a_on >= 0) & (a_on != a_off)
    assert added.any()  # the choice between labellings happens on these frames
    for f, j in zip(*np.nonzero(added), strict=True):
        assert (alternatives[f][:, j] == a_on[f, j]).any()

    def wrong(a: np.ndarray) -> int:
        return int(((a >= 0) & (a != clouds.truth)).sum())

    assert wrong(a_off) > 0 and wrong(a_on) < wrong(a_off)
    assert (a_on >= 0).sum() >= 0.8 * (a_off >= 0).sum()
    assert ((a_on < 0) | (conf > 0)).all()
    for f in range(0, clouds.n_frames, 7):  # one frame a call gives the batch's answer
        assert np.array_equal(on.label_frame(clouds.frame(f), vertical_axis=2).assignment, a_on[f])


def test_verifier_and_rule_round_trip_and_are_validated(model, small_model_path: Path,
                                                        tmp_path: Path) -> None:
    old = model_io.load(small_model_path)  # written before verification existed: loads with it off
    assert old.verifier is None and old.rules.verify_markers is False
    path = tmp_path / "v.model"
    model_io.save(model, path)
    again = model_io.load(path)
    assert again.rules == model.rules and again.rules.verify_markers
    for name in ("mean", "std", "loadings", "uniqueness"):
        assert np.array_equal(getattr(again.verifier, name), getattr(model.verifier, name))
    assert again.verifier.shrinkage == model.verifier.shrinkage
    assert model_io.dumps(again) == model_io.dumps(model)

    def rewritten(change) -> bytes:
        doc = json.loads(model_io.dumps(model))
        change(doc["payload"])
        body = model_io._canonical(doc["payload"])
        doc["sha256"] = hashlib.sha256(body).hexdigest()
        return json.dumps(doc).encode()

    with pytest.raises(ModelFormatError, match="verifier covers"):
        model_io.loads(rewritten(lambda p: p["verifier"].update(
            {k: p["verifier"][k][:-1] for k in ("mean", "std", "loadings", "uniqueness")})))
    with pytest.raises(ModelFormatError, match="verifier is malformed"):
        model_io.loads(rewritten(lambda p: p["verifier"]["uniqueness"].__setitem__(0, -1.0)))
    with pytest.raises(ModelFormatError, match="no verifier"):
        model_io.loads(rewritten(lambda p: p.pop("verifier")))
    with pytest.raises(ModelFormatError):
        LabellingRules.from_dict({"max_deviation": float("nan")})
    assert LabellingRules.from_dict({"max_deviation": -4.5}).max_deviation == -4.5  # a deviate: signed
    with pytest.raises(ModelFormatError):
        LabellingRules.from_dict({"min_margin": -0.1})  # the other thresholds stay >= 0
    with pytest.raises(ModelFormatError):
        LabellingRules.from_dict({"verify_markers": 1})
    with pytest.raises(ValueError):
        Verifier(np.zeros(3), np.ones(3), np.zeros((2, 1)), np.ones(3), 0.3)


def test_eval_cli_measures_the_verification(model, tmp_path: Path) -> None:
    """`mocaplabel eval --max-deviation`: the rule reaches the protocol and the report."""
    import subprocess
    import sys

    path = tmp_path / "v.model"
    off = LabellingRules(occlusion_search=True)  # verification off in the file: the option turns it on
    meta = {**model.meta, "labelling_rules": off.to_dict()}
    model_io.save(dataclasses.replace(model, rules=off, meta=meta), path)
    assert not model_io.load(path).rules.verify_markers
    out = tmp_path / "r.json"
    res = subprocess.run([sys.executable, "-m", "apps.cli", "eval",
                          str(data_path("gait-walknorm", HELD_OUT_TRIALS[0])), "--model", str(path),
                          "--frames", "40", "--occlusions", "2", "--max-deviation", "-3",
                          "--json", str(out)], capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stderr
    report = json.loads(out.read_text())
    assert report["rules"]["verify_markers"] and report["rules"]["max_deviation"] == -3.0
    assert report["total"]["assigned"] > 0


def _reference_deviations(verifier: Verifier, solver, pts: np.ndarray, assignment: np.ndarray,
                          features: np.ndarray | None = None) -> np.ndarray:
    """The plain numpy definition of ``marker_deviations`` (the compiled kernel is checked against it):
    features from ``evaluate_pool``, the factors' posterior by matrix slicing, Woodbury for the rest."""
    from mocaplabel.pool import FeaturePool, evaluate_pool

    n_model = len(assignment)
    out = np.full(n_model, np.nan)
    on = assignment >= 0
    if on.sum() < 3:
        return out
    reads = solver.reads_
    labelled = np.full((1, n_model, 3), np.nan)
    labelled[0, on] = pts[assignment[on]]
    v = evaluate_pool(FeaturePool(solver.kinds_, solver.idx_), labelled)[0].astype(np.float64)
    ok = np.isfinite(v) if features is None else np.isfinite(v) & features
    ev = np.flatnonzero(ok)
    z = (v[ev] - verifier.mean[ev]) / verifier.std[ev]
    w, psi = verifier.loadings[ev], verifier.uniqueness[ev]
    wp = w / psi[:, None]
    gram, proj = w.T @ wp, wp.T @ z
    eye = np.eye(verifier.rank)
    for m in np.flatnonzero(on):
        f = reads[m, ev]
        k = int(f.sum())
        if not k:
            continue
        wf, wpf, zf, pf = w[f], wp[f], z[f], psi[f]
        s_inv = eye + gram - wf.T @ wpf
        e = zf - wf @ np.linalg.solve(s_inv, proj - wpf.T @ zf)
        u = wpf.T @ e
        d2 = float(e @ (e / pf) - u @ np.linalg.solve(s_inv + wf.T @ wpf, u))
        a = 2.0 / (9.0 * k)
        out[m] = ((max(d2, 0.0) / k) ** (1.0 / 3.0) - (1.0 - a)) / np.sqrt(a)
    return out


def test_compiled_deviations_match_the_numpy_definition(model, held_out) -> None:
    """kernels.factor_deviations against the numpy definition, on held-out clouds with 4 hidden + 2
    ghosts and their true labelling, with a ghost given to a hidden marker, and on a feature subset
    (what subject adaptation uses). The numpy path evaluates features in float32, so 1e-4 apart."""
    s = model.solvers[0]
    clouds = corrupt(held_out, np.random.default_rng(5), n_occluded=4, n_ghosts=2)
    subset = np.random.default_rng(6).random(len(s.kinds_)) < 0.7
    checked = 0
    for f in range(clouds.n_frames):
        pts, truth = clouds.frame(f), clouds.truth[f]
        ghost = np.setdiff1d(np.arange(len(pts)), truth[truth >= 0])[0]
        wrong = truth.copy()
        wrong[np.flatnonzero(truth < 0)[0]] = ghost
        for a in (truth, wrong):
            for feats in (None, subset):
                got = marker_deviations(model.verifier, s, pts, a, features=feats)
                ref = _reference_deviations(model.verifier, s, pts, a, feats)
                np.testing.assert_array_equal(np.isnan(got), np.isnan(ref))
                np.testing.assert_allclose(got[~np.isnan(got)], ref[~np.isnan(ref)], atol=1e-4, rtol=0)
                checked += int((~np.isnan(got)).sum())
    assert checked > 20 * clouds.n_frames
