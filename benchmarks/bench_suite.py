"""The figures some tests used to measure over whole trials, measured here instead (the tests assert the
same behaviour on fewer frames; benchmarks/results/suite.md has the figures and the commands).

``subject``: ``tests/core/test_subject.py::test_adapting_to_the_trial_cuts_false_assignments`` on a whole
trial or on every ``--step``-th frame of it. The test's model (the session's small model, 8 training
subjects, fast settings, with pair classifiers, a verifier and a subject prior fitted on those 8, the
occlusion search on) labels the trial at 4 hidden + 2 ghosts per frame twice: adapted to the subject
(both passes over the trial's clouds) and per frame with the cross-subject verifier. Prints FA/FO of
each, the profile and the test's two margins (adapted FA <= cross FA / 4; adapted FO <= cross FO - 0.1).

    PYTHONPATH=. nice -n 10 python benchmarks/bench_suite.py subject --trials walkNorm_NP1026a11.c3d
    PYTHONPATH=. nice -n 10 python benchmarks/bench_suite.py subject --step 2 \\
        --trials walkNorm_NP1010a15.c3d walkNorm_NP1023a03.c3d walkNorm_NP1025a16.c3d --seeds 0 1 2
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("NUMBA_NUM_THREADS", "1")

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def subject_model():
    """The model of tests/core/test_subject.py's ``model`` fixture, built by the same function."""
    from mocaplabel import model_io
    from tests.conftest import TRAIN_TRIALS, trained_model_bytes
    from tests.core.test_subject import adapting_model

    return adapting_model(model_io.loads(trained_model_bytes(TRAIN_TRIALS)))


def subject(trial_names: list[str], step: int, seeds: list[int]) -> list[dict]:
    """One row per trial and seed: the adapted and the per-frame (cross-subject verifier) rates."""
    from mocaplabel.dataset import labelled_frames
    from mocaplabel.evaluation import make_clouds, score
    from mocaplabel.markers import load_marker_model
    from tests.conftest import walknorm_trial
    from tests.core.test_subject import _adapted, _verified

    t0 = time.perf_counter()
    model = subject_model()
    print(f"model built in {time.perf_counter() - t0:.0f} s", flush=True)
    rows = []
    for trial_name, seed in [(t, s) for t in trial_names for s in seeds]:
        frames = labelled_frames([walknorm_trial(trial_name)], load_marker_model("helen-hayes-15"), 1)[0]
        frames = frames[::step]
        t0 = time.perf_counter()
        cl = make_clouds(frames, occlusions=4, ghosts=2, seed=seed)
        a, _conf, profile = _adapted(model, cl.points, cl.offsets)
        per_frame = _verified(model, cl.points, cl.offsets)
        adapted, cross = score(a, cl.truth)["rates"], score(per_frame, cl.truth)["rates"]
        row = {
            "trial": trial_name, "step": step, "seed": seed, "frames": cl.n_frames,
            "profile_frames": None if profile is None else int(profile.frames),
            "profiled": None if profile is None else float(profile.profiled.mean()),
            "adapted_fa": adapted["fa"], "adapted_fo": adapted["fo"],
            "cross_fa": cross["fa"], "cross_fo": cross["fo"],
            "fa_test_holds": adapted["fa"] <= cross["fa"] / 4,
            "fo_test_holds": adapted["fo"] <= cross["fo"] - 0.1,
            "seconds": round(time.perf_counter() - t0, 1),
        }
        print(json.dumps(row), flush=True)
        rows.append(row)
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="what", required=True)
    s = sub.add_parser("subject", help="subject adaptation over one trial, adapted vs per frame")
    s.add_argument("--trials", nargs="+", default=["walkNorm_NP1026a11.c3d"])
    s.add_argument("--step", type=int, default=1, help="every step-th frame (1: the whole trial)")
    s.add_argument("--seeds", type=int, nargs="+", default=[0])
    args = ap.parse_args()
    if args.step < 1:
        ap.error("--step must be >= 1")
    subject(args.trials, args.step, args.seeds)


if __name__ == "__main__":
    main()
