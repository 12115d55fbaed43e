"""Subject adaptation (mocaplabel.subject) on real held-out walkNorm trials."""

from __future__ import annotations

import dataclasses
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from mocaplabel import model_io
from mocaplabel.dataset import labelled_frames
from mocaplabel.errors import ModelFormatError
from mocaplabel.evaluation import make_clouds, score
from mocaplabel.geometry import to_canonical
from mocaplabel.io import read_trial
from mocaplabel.labelling import NODE_BUDGET, Labeller, LabellingOptions, OptionsError
from mocaplabel.labelling.subject import label_subject
from mocaplabel.model import LabellingRules
from mocaplabel.subject import SubjectPrior, adapted_deviations, fit_profile, fit_subject_prior
from mocaplabel.training.occlusion import add_pair_classifiers
from mocaplabel.verify import fit_verifier, marker_deviations
from tests.conftest import HELD_OUT_TRIALS, TRAIN_TRIALS, complete_frames, data_path, walknorm_trial

# The small test model (8 subjects, fast settings, pairs, no occlusion mining) sits higher on the
# cross-subject scale than the benchmark's mined one (test_verify.py: -3 there vs -4.5); the adapted
# threshold is the benchmark's, chosen on validation subjects (benchmarks/bench_subject.py).
CROSS, ADAPTED = -3.0, 4.0


def _adapted(model, points: np.ndarray, offsets: np.ndarray):
    """Both passes of subject adaptation over one person's clouds, under the model's own rules."""
    return label_subject(model, points, offsets, model.rules, NODE_BUDGET)


def _verified(model, points: np.ndarray, offsets: np.ndarray) -> np.ndarray:
    """Per frame, with the cross-subject verifier on: what adaptation is compared with."""
    options = LabellingOptions(rules={"verify_markers": True}, adapt_subject=False)
    return Labeller(model, options).label_frames(points, offsets)[0]


@pytest.fixture(scope="module")
def model(small_model_path: Path):
    """The small model (fresh copy) with pair classifiers, a verifier and a subject prior fitted on its
    eight training subjects, the occlusion search on."""
    return adapting_model(model_io.load(small_model_path))


def adapting_model(m):
    """``m``, the small model, given pair classifiers, a verifier and a subject prior fitted on its eight
    training subjects, and the occlusion search (also benchmarks/bench_suite.py's model)."""
    frames, groups = complete_frames(TRAIN_TRIALS, 4)
    add_pair_classifiers(m.solvers[0], frames, groups)
    m.verifier = fit_verifier(m.solvers[0], frames, groups)
    m.subject_prior = fit_subject_prior(m.solvers[0], frames, groups)
    m.rules = LabellingRules(occlusion_search=True, occlusion_ratio=0.1, max_deviation=CROSS,
                             subject_max_deviation=ADAPTED)
    m.meta["labelling_rules"] = m.rules.to_dict()
    return m


@pytest.fixture(scope="module")
def unseen() -> np.ndarray:
    """Every frame of one held-out subject's trial (canonical, labelled)."""
    from mocaplabel.markers import load_marker_model

    trial = walknorm_trial(HELD_OUT_TRIALS[1])
    return labelled_frames([trial], load_marker_model("helen-hayes-15"), 1)[0]


def test_a_marker_30_mm_off_fits_a_new_person_but_not_this_one(model, unseen) -> None:
    """A marker moved 30 mm (a ghost next to where a hidden marker really is): the cross-subject verifier
    must let most such points through, since a new person may be built that way; against the person
    profiled from the trial nearly all are rejected, while nearly every true marker still fits."""
    s = model.solvers[0]
    complete = unseen[np.isfinite(unseen).all(axis=(1, 2))][::5]
    truth = np.tile(np.arange(15), (len(complete), 1))
    offsets = np.arange(len(complete) + 1) * 15
    profile = fit_profile(model.subject_prior, s, complete.reshape(-1, 3), offsets, truth)
    assert profile.profiled.all() and profile.frames == len(complete)
    rng = np.random.default_rng(3)
    cross = adapted = n = 0
    for frame in complete[:40]:
        for j in rng.choice(15, size=3, replace=False):
            d = rng.normal(size=3)
            cloud = frame.copy()
            cloud[j] += 30.0 * d / np.linalg.norm(d)
            cross += int(marker_deviations(model.verifier, s, cloud, np.arange(15))[j] > CROSS)
            dev, covered = adapted_deviations(model.subject_prior, profile, s, cloud, np.array([0, 15]),
                                              np.arange(15)[None])
            assert covered.all()
            adapted += int(dev[0, j] > ADAPTED)
            n += 1
    assert cross / n <= 0.6  # measured 0.39
    assert adapted / n >= 0.9  # measured 0.93
    kept, _ = adapted_deviations(model.subject_prior, profile, s, complete.reshape(-1, 3), offsets, truth)
    assert (np.nan_to_num(kept, nan=np.inf) <= ADAPTED).mean() >= 0.95  # measured 0.975


def test_adapting_to_the_trial_cuts_false_assignments(model, unseen) -> None:
    """The whole held-out trial at 4 hidden + 2 ghosts per frame, labelled together: far fewer wrong
    labels than per frame with the cross-subject verifier, and fewer false occlusions."""
    cl = make_clouds(unseen, occlusions=4, ghosts=2, seed=0)
    a, conf, profile = _adapted(model, cl.points, cl.offsets)
    # the small model labels something in 75 % of these frames (no occlusion mining)
    assert profile is not None and profile.frames > 0.5 * cl.n_frames
    assert profile.profiled.mean() >= 0.95, profile.profiled.mean()
    assert ((conf > 0) == (a >= 0)).all()
    per_frame = _verified(model, cl.points, cl.offsets)
    adapted, cross = score(a, cl.truth)["rates"], score(per_frame, cl.truth)["rates"]
    assert adapted["fa"] <= cross["fa"] / 4  # measured 0.03 % vs 1.75 %
    # where several labellings fit the frame, the person picks (no occlusion mining in this model, so
    # many frames have several): measured FO 35.4 % vs 57.8 %
    assert adapted["fo"] <= cross["fo"] - 0.1


def test_frame_order_carries_nothing(model, unseen) -> None:
    """The profile is a median over a set of frames: the shuffled trial gets the same profile, and every
    frame the same labels."""
    cl = make_clouds(unseen[:200], occlusions=3, ghosts=1, seed=5)
    perm = np.random.default_rng(1).permutation(cl.n_frames)
    pts = np.concatenate([cl.frame(f) for f in perm])
    offsets = np.concatenate([[0], np.cumsum(np.diff(cl.offsets)[perm])])
    a, _, p = _adapted(model, cl.points, cl.offsets)
    b, _, q = _adapted(model, pts, offsets)
    assert np.array_equal(p.mean, q.mean) and np.array_equal(p.profiled, q.profiled)
    assert np.array_equal(a[perm], b)


def test_a_short_trial_gets_the_per_frame_answer(model, unseen) -> None:
    """Fewer labelled frames than adapt_min_frames: no person to estimate, so no profile and exactly the
    per-frame labelling with cross-subject verification; a feature seen in too few frames keeps the
    training mean and is not used."""
    cl = make_clouds(unseen[:12], occlusions=4, ghosts=2, seed=2)
    a, _, profile = _adapted(model, cl.points, cl.offsets)
    assert profile is None
    assert np.array_equal(a, _verified(model, cl.points, cl.offsets))
    raw = np.tile(np.arange(15), (12, 1))
    pts = unseen[:12].reshape(-1, 3)
    few = fit_profile(model.subject_prior, model.solvers[0], pts, np.arange(13) * 15, raw, min_frames=20)
    assert not few.profiled.any() and np.array_equal(few.mean, model.subject_prior.mean)


def _anonymous_trial(occluded: int = 2, ghosts: int = 1):
    """A held-out trial as a lab's upload: per frame its 15 markers with ``occluded`` hidden and
    ``ghosts`` added, re-shuffled into anonymous channels (NaN-padded). Returns (trial, truth (T, 15)
    channel of each marker, -1 hidden)."""
    from mocaplabel.corruption import corrupt
    from mocaplabel.markers import load_marker_model
    from mocaplabel.trial import Trial

    src = walknorm_trial(HELD_OUT_TRIALS[0])
    pts, _ = load_marker_model("helen-hayes-15").extract(src)
    cl = corrupt(pts, np.random.default_rng(4), n_occluded=occluded, n_ghosts=ghosts)
    width = int(np.diff(cl.offsets).max())
    chans = np.full((cl.n_frames, width, 3), np.nan)
    for f in range(cl.n_frames):
        chans[f, : cl.offsets[f + 1] - cl.offsets[f]] = cl.frame(f)
    trial = Trial(tuple(f"*{k}" for k in range(width)), chans, src.rate, "mm", src.vertical_axis, None,
                  {"vertical_sign": src.meta.get("vertical_sign", 1)})
    return trial, cl.truth


def test_label_trial_adapts_and_reports_it(model) -> None:
    """An anonymous upload (2 hidden + 1 ghost per frame) through the pipeline: the summary says the
    adaptation ran, and it labels with fewer mistakes than per frame."""
    trial, truth = _anonymous_trial()
    labels = Labeller(model, LabellingOptions(adapt_subject=True)).label_trial(trial)
    summary = labels.summary()["subject_adaptation"]
    assert summary["frames"] > 0.9 * trial.n_frames and summary["profiled"] >= 0.95
    off = Labeller(model, LabellingOptions(adapt_subject=False)).label_trial(trial)
    assert off.subject is None and "subject_adaptation" not in off.summary()
    adapted, per_frame = score(labels.assignment, truth)["rates"], score(off.assignment, truth)["rates"]
    assert adapted["recall"] >= 0.8 and adapted["fa"] <= 0.002
    assert adapted["fa"] <= per_frame["fa"]


def test_model_file_keeps_the_prior_and_refuses_bad_ones(model, tmp_path: Path) -> None:
    path = tmp_path / "adapted.model"
    m = dataclasses.replace(model, rules=dataclasses.replace(model.rules, adapt_subject=True))
    m.meta = {**model.meta, "labelling_rules": m.rules.to_dict()}
    model_io.save(m, path)
    back = model_io.load(path)
    assert back.rules.adapt_subject and isinstance(back.subject_prior, SubjectPrior)
    for name in ("mean", "std", "loadings", "uniqueness"):
        assert np.array_equal(getattr(back.subject_prior, name), getattr(model.subject_prior, name))

    def rewrite(edit) -> Path:
        import hashlib

        doc = json.loads(path.read_text())
        edit(doc["payload"])
        body = json.dumps(doc["payload"], sort_keys=True, separators=(",", ":"), allow_nan=False).encode()
        doc["sha256"] = hashlib.sha256(body).hexdigest()
        out = tmp_path / "edited.model"
        out.write_text(json.dumps(doc))
        return out

    with pytest.raises(ModelFormatError, match="adapt_subject but the model has no subject prior"):
        model_io.load(rewrite(lambda p: p.pop("subject_prior")))
    with pytest.raises(ModelFormatError, match="subject prior covers"):
        model_io.load(rewrite(lambda p: p["subject_prior"].update(
            {k: p["subject_prior"][k][:-1] for k in ("mean", "std", "uniqueness", "loadings")})))
    def negative_std(p: dict) -> None:
        p["subject_prior"]["std"] = [-1.0] * len(p["subject_prior"]["std"])

    with pytest.raises(ModelFormatError, match="subject prior is malformed"):
        model_io.load(rewrite(negative_std))
    with pytest.raises(OptionsError, match="subject prior"):
        _adapted(dataclasses.replace(model, subject_prior=None), np.zeros((0, 3)), np.zeros(1, dtype=int))


def test_one_subject_cannot_fit_a_prior(model) -> None:
    from mocaplabel.errors import TrainingDataError

    frames, groups = complete_frames(TRAIN_TRIALS[:1], 4)
    with pytest.raises(TrainingDataError, match="2\\+ subjects"):
        fit_subject_prior(model.solvers[0], frames, groups)


def test_cli_label_adapt_subject(model, tmp_path: Path) -> None:
    """`mocaplabel label --adapt-subject`: labelled C3D written and the adaptation reported; a model
    without a prior is refused with exit code 2 and one readable line."""
    from mocaplabel.io import write_labelled_c3d

    path = tmp_path / "m.model"
    model_io.save(model, path)
    trial, _ = _anonymous_trial()
    anon = tmp_path / "anon.c3d"
    write_labelled_c3d(anon, marker_names=[], labelled=np.zeros((trial.n_frames, 0, 3)), extra=trial.points,
                       rate=trial.rate, source=None, vertical_axis=trial.vertical_axis)
    out, doc = tmp_path / "out.c3d", tmp_path / "out.json"
    cmd = [sys.executable, "-m", "apps.cli", "label", str(anon), "--model", str(path), "-o", str(out)]
    res = subprocess.run([*cmd, "--adapt-subject", "--json", str(doc)], capture_output=True, text=True,
                         timeout=300)
    assert res.returncode == 0, res.stderr
    assert "adapted to the subject from" in res.stdout and out.stat().st_size > 0
    assert json.loads(doc.read_text())["subject_adaptation"]["frames"] > 0
    bare = dataclasses.replace(model, subject_prior=None)
    model_io.save(bare, path)
    res = subprocess.run([*cmd, "--adapt-subject"], capture_output=True, text=True, timeout=300)
    assert res.returncode == 2 and "subject prior" in res.stderr
    assert "Traceback" not in res.stderr and len(res.stderr.strip().splitlines()) == 1


def test_a_stream_adapts_after_its_first_frames_and_never_looks_ahead(model) -> None:
    """Labeller.stream (what gRPC StreamLabels with adapt_subject runs): the first frames get the per-frame
    answer, later ones are checked against the person profiled from earlier frames only; over the stream
    it makes fewer mistakes than per frame, and a frame's answer does not depend on frames after it."""
    trial, truth = _anonymous_trial(occluded=4, ghosts=2)
    clouds = [trial.points[t][np.isfinite(trial.points[t]).all(axis=1)] for t in range(trial.n_frames)]
    adapter = Labeller(model).stream()
    got, adapted = [], []
    for cloud in clouds:
        labels, flag = adapter.label(cloud, trial.vertical_axis)
        a, conf = labels.assignment, labels.confidence
        assert ((conf > 0) == (a >= 0)).all()
        got.append(a)
        adapted.append(flag)
    adapted = np.array(adapted)
    first = int(np.argmax(adapted))
    assert 20 <= first <= 40 and adapted[first:].all()  # 20 labelled frames, then every frame
    per_frame = Labeller(model, LabellingOptions(rules={"adapt_min_frames": 10**9})).stream()
    plain = np.array([per_frame.label(c, trial.vertical_axis)[0].assignment for c in clouds])
    np.testing.assert_array_equal(np.array(got)[:first], plain[:first])
    streamed, alone = score(np.array(got), truth)["rates"], score(plain, truth)["rates"]
    assert streamed["fa"] <= alone["fa"] / 2 and streamed["fo"] <= alone["fo"] + 0.03
    # causal: replaying the first 150 frames alone gives the same answers for them
    replay = Labeller(model).stream()
    np.testing.assert_array_equal([replay.label(c, trial.vertical_axis)[0].assignment for c in clouds[:150]],
                                  np.array(got)[:150])
    with pytest.raises(OptionsError, match="subject prior"):
        Labeller(dataclasses.replace(model, subject_prior=None), LabellingOptions(adapt_subject=True))


def test_cli_eval_adapt_subject(model, tmp_path: Path) -> None:
    """`mocaplabel eval --adapt-subject`: the per-trial protocol, with each trial's profile in the JSON;
    combined with --grid it is refused with exit code 2 and one line."""
    path, out = tmp_path / "m.model", tmp_path / "eval.json"
    model_io.save(model, path)
    trial = str(data_path("gait-walknorm", HELD_OUT_TRIALS[0]))
    cmd = [sys.executable, "-m", "apps.cli", "eval", trial, "--model", str(path), "--adapt-subject"]
    res = subprocess.run([*cmd, "--occlusions", "2", "--ghosts", "1", "--json", str(out)],
                         capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr
    report = json.loads(out.read_text())
    assert report["trials"] == 1 and report["frames"] == read_trial(trial).n_frames
    assert report["profiles"][0]["frames"] > 0 and report["rules"]["adapt_subject"] is True
    assert report["rates"]["fa"] <= 0.002 and report["rates"]["recall"] >= 0.8
    res = subprocess.run([*cmd, "--grid"], capture_output=True, text=True, timeout=300)
    assert res.returncode == 2 and "--adapt-subject measures whole trials" in res.stderr
    assert "Traceback" not in res.stderr and len(res.stderr.strip().splitlines()) == 1


def test_passes_choose_between_labellings_only_on_what_fits() -> None:
    """SubjectPasses.assignment on small arrays: a frame's decided labelling is checked marker by
    marker; where only some of its maximal labellings fit the person, the markers those agree on are
    taken; a marker with no profiled feature is never judged against the person (share 0)."""
    from mocaplabel.labelling.subject import SubjectPasses
    from mocaplabel.subject import SubjectProfile

    raw = np.array([[0, 1, 2, -1], [3, 4, 5, 6]])
    cross = np.full(raw.shape, -9.0)
    adapted = np.array([[0.0, 9.0, 0.0, -np.inf], [0.0, 0.0, 0.0, -np.inf]])
    share = np.array([[1.0, 1.0, 1.0, 0.0], [1.0, 1.0, 1.0, 0.0]])
    cross[1, 3] = 5.0  # unprofiled marker of frame 1: the cross-subject check drops it
    alt = {"alt_frame": np.array([0, 0, 0]),
           "alt_raw": np.array([[0, 1, 2, -1], [0, 3, 2, 1], [0, 3, 2, -1]]),
           "alt_cross": np.full((3, 4), -9.0), "alt_share": np.ones((3, 4)),
           "alt_adapted": np.array([[0.0, 9.0, 0.0, 0.0], [0.0, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 0.0]])}
    profile = SubjectProfile(np.zeros(1), np.ones(1, dtype=bool), 2)
    plain = SubjectPasses(raw, cross, profile, adapted, share).assignment(-4.5, 4.0, 0.5)
    np.testing.assert_array_equal(plain, [[0, -1, 2, -1], [3, 4, 5, -1]])
    chosen = SubjectPasses(raw, cross, profile, adapted, share, **alt).assignment(-4.5, 4.0, 0.5)
    # labellings 2 and 3 fit, and agree on markers 0-2; they disagree on marker 3
    np.testing.assert_array_equal(chosen, [[0, 3, 2, -1], [3, 4, 5, -1]])
    everyone = SubjectPasses(raw, cross, profile, adapted, share).assignment(-4.5, 4.0, 0.0)
    assert everyone[1, 3] == -1  # share 0 is not "enough profiled" even at adapt_min_share 0
    assert len(np.unique(chosen[0][chosen[0] >= 0])) == (chosen[0] >= 0).sum()


def test_stream_window_and_refits(model) -> None:
    """A small window wraps: profiles are refitted as labelled frames double (20, 40, then every 30) and
    each is the median of the last ``window`` pass-1 rows. Nonsense sizes are refused."""
    trial, _ = _anonymous_trial()
    clouds = [trial.points[t][np.isfinite(trial.points[t]).all(axis=1)] for t in range(trial.n_frames)]
    adapter = Labeller(model).stream(window=50, refit_every=30).adapter
    refits, last = [], None
    for cloud in clouds[:200]:
        adapter.label(to_canonical(cloud, trial.vertical_axis))
        if adapter.profile_ is not last:
            last = adapter.profile_
            refits.append(adapter._kept)
            rows = adapter._values[: min(adapter._kept, 50)]
            expect = np.where(np.isfinite(rows).sum(axis=0) >= 10,
                              np.nanmedian(np.where(np.isfinite(rows), rows, np.nan), axis=0), last.mean)
            np.testing.assert_allclose(last.mean, expect, rtol=1e-6)
    assert refits[:4] == [20, 40, 70, 100]
    for bad in ({"window": 0}, {"refit_every": 0}):
        with pytest.raises(ValueError, match=">= 1"):
            Labeller(model).stream(**bad)


def test_rules_and_labellings_are_checked(model, tmp_path: Path) -> None:
    """adapt_subject without the occlusion search is refused when a model file loads; a labelling of the
    wrong shape, or pointing past its cloud, is refused before the compiled kernel sees it."""
    from mocaplabel.verify import labelling_row

    bad = dataclasses.replace(model, rules=dataclasses.replace(model.rules, occlusion_search=False,
                                                               adapt_subject=True))
    bad.meta = {**model.meta, "labelling_rules": bad.rules.to_dict()}
    path = tmp_path / "bad.model"
    model_io.save(bad, path)
    with pytest.raises(ModelFormatError, match="without occlusion_search"):
        model_io.load(path)
    pts = np.zeros((12, 3))
    for a in (np.arange(5), np.r_[np.arange(14), 12]):
        with pytest.raises(ValueError, match="labelling of 15 markers"):
            labelling_row(model.solvers[0], pts, a)
