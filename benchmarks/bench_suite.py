"""The figures some tests used to measure over whole trials, measured here instead (the tests assert the
same behaviour on fewer frames; benchmarks/results/suite.md has the figures and the commands).

``subject``: ``tests/core/test_subject.py::test_adapting_to_the_trial_cuts_false_assignments`` on a whole
trial or on every ``--step``-th frame of it. The test's model (the session's small model, 8 training
subjects, fast settings, with pair classifiers, a verifier and a subject prior fitted on those 8, the
occlusion search on) labels the trial at 4 hidden + 2 ghosts per frame twice: adapted to the subject
(both passes over the trial's clouds) and per frame with the cross-subject verifier. Prints FA/FO of
each, the profile and the test's two margins (adapted FA <= cross FA / 4; adapted FO <= cross FO - 0.1).

``compile``: what labelling one upload costs in a process whose numba cache is empty (a clean clone's
first job): the shipped gait model labels a 431-frame anonymous capture (NP1022a05) adapted, per frame
(occlusion search) and every 20th frame alone; prints each step's time, the process's CPU, a sha256 of
each assignment (to compare two trees) and the compilations per kernel (a ``numba:compile`` listener).
Run it with an empty ``NUMBA_CACHE_DIR`` to see the cold cost, a second time to see the warm one.

    NUMBA_CACHE_DIR=$(mktemp -d) PYTHONPATH=. nice -n 10 python benchmarks/bench_suite.py compile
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


def compile_cost(tmp: Path) -> None:
    """The labelling steps of one upload, timed, with the kernels compiled on the way counted."""
    import hashlib
    import resource
    from collections import Counter, defaultdict

    import numpy as np
    from numba.core import event

    seconds: dict[str, float] = defaultdict(float)
    counts: Counter = Counter()
    started: list[float] = []

    class Compiles(event.Listener):
        def on_start(self, ev) -> None:
            started.append(time.perf_counter())

        def on_end(self, ev) -> None:
            func = getattr(ev.data.get("dispatcher"), "py_func", None)
            name = func.__qualname__ if func is not None else "?"
            seconds[name] += time.perf_counter() - started.pop()
            counts[name] += 1

    event.register("numba:compile", Compiles())
    from mocaplabel import model_io
    from mocaplabel.io import read_trial
    from mocaplabel.labelling import Labeller, LabellingOptions
    from models_store.default import default_model_files
    from tests.conftest import data_path
    from tests.support.api_stack import unlabelled_capture

    model = model_io.load(default_model_files("gait", "helen-hayes-15")[0])
    capture = unlabelled_capture(data_path("gait-walknorm", "walkNorm_NP1022a05.c3d"), tmp / "capture.c3d")
    trial = read_trial(capture)
    out = {}
    for name, adapt in (("adapted", True), ("per frame", False)):
        t0 = time.perf_counter()
        out[name] = Labeller(model, LabellingOptions(adapt_subject=adapt)).label_trial(trial).assignment
        print(f"{name}: {time.perf_counter() - t0:.1f} s", flush=True)
    t0 = time.perf_counter()
    labeller, single = Labeller(model, LabellingOptions(adapt_subject=False)), []
    for f in range(0, trial.n_frames, 20):
        cloud = trial.points[f][np.isfinite(trial.points[f]).all(axis=1)]
        single.append(labeller.label_frame(cloud, vertical_axis=trial.vertical_axis)
                      .marker_of_candidates(len(cloud)))
    out["single frames"] = np.concatenate(single)
    print(f"single frames: {time.perf_counter() - t0:.1f} s", flush=True)
    use = resource.getrusage(resource.RUSAGE_SELF)
    print(f"process CPU: {use.ru_utime:.1f} s user + {use.ru_stime:.1f} s sys")
    for name, a in out.items():
        digest = hashlib.sha256(np.ascontiguousarray(np.asarray(a, dtype=np.int64)).tobytes()).hexdigest()
        print(f"{name}: sha256 {digest[:16]}, {int((np.asarray(a) >= 0).sum())} labels")
    for name, sec in sorted(seconds.items(), key=lambda kv: -kv[1])[:12]:
        print(f"{sec:8.1f} s  x{counts[name]}  {name} (with what it compiled inside)")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="what", required=True)
    s = sub.add_parser("subject", help="subject adaptation over one trial, adapted vs per frame")
    s.add_argument("--trials", nargs="+", default=["walkNorm_NP1026a11.c3d"])
    s.add_argument("--step", type=int, default=1, help="every step-th frame (1: the whole trial)")
    s.add_argument("--seeds", type=int, nargs="+", default=[0])
    sub.add_parser("compile", help="one upload's labelling in this process, compilations counted")
    args = ap.parse_args()
    if args.what == "compile":
        import tempfile

        with tempfile.TemporaryDirectory() as tmp:
            compile_cost(Path(tmp))
        return
    if args.step < 1:
        ap.error("--step must be >= 1")
    subject(args.trials, args.step, args.seeds)


if __name__ == "__main__":
    main()
