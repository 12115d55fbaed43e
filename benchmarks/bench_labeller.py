"""Per-frame labelling speed through the entry point every transport uses, before and after a change.

    OMP_NUM_THREADS=1 NUMBA_NUM_THREADS=1 python benchmarks/bench_labeller.py [--model PATH] [--tree DIR]

Frames: every complete frame of the model's held-out walkNorm test subjects (``meta.training``; every
subject not trained on, when the model does not say), 15 shuffled points + 2 ghosts, seeded. Timed,
``--runs`` times each, on one thread: a batch of all clouds (``Labeller.label_frames``: what eval, jobs
and the CLI run), and one cloud a call (``Labeller.label_frame``: REST ``/v1/label`` and gRPC). ``--tree``
imports ``mocaplabel`` from another checkout (e.g. ``git worktree add /work/wt-before c3089ff``); a tree
from before the Labeller is timed through ``LabellingModel.label_batch`` and ``label``, its equivalents.
Reports medians of wall-clock and CPU-time frames/s (CPU time is the steadier figure on a shared
machine), the 1-minute load average around each run (the machine has 2 shared cores: other work runs
meanwhile) and a digest of the assignments, equal when both trees agree.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("NUMBA_NUM_THREADS", "1")

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
DATA = Path(os.environ.get("MOCAPLABEL_DATA", ROOT.parent / "shared" / "data"))


def calls(model) -> tuple:
    """(label canonical clouds in a batch, label one cloud) of the tree under test."""
    try:
        from mocaplabel.labelling import Labeller, LabellingOptions
    except ImportError:  # a tree from before the Labeller
        return model.label_batch, model.label
    labeller = Labeller(model, LabellingOptions(adapt_subject=False))
    return labeller.label_frames, labeller.label_frame


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--model", type=Path, default=ROOT / "mocaplabel" / "data" / "gait-helen-hayes-15.model")
    ap.add_argument("--tree", type=Path, help="import mocaplabel from this checkout")
    ap.add_argument("--frames", type=int, default=3000, help="clouds (the first ones of the test frames)")
    ap.add_argument("--single", type=int, default=1000, help="clouds labelled one a call")
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--json", type=Path)
    args = ap.parse_args()
    sys.path.insert(0, str((args.tree or ROOT).resolve()))
    import mocaplabel
    from mocaplabel import model_io
    from mocaplabel.corruption import corrupt
    from mocaplabel.dataset import labelled_frames, subject_id
    from mocaplabel.io import read_trial

    model = model_io.load(args.model)
    trials = [read_trial(f) for f in sorted((DATA / "gait-walknorm").glob("*.c3d"))]
    training = model.meta.get("training", {})
    test = set(training.get("test_subjects") or ()) or \
        {subject_id(t) for t in trials} - set(training.get("subjects", ()))
    frames, _ = labelled_frames([t for t in trials if subject_id(t) in test], model.marker_model, 1)
    frames = frames[np.isfinite(frames).all(axis=(1, 2))][: args.frames]
    clouds = corrupt(frames, np.random.default_rng(40), n_ghosts=2)
    batch, one = calls(model)
    batch(clouds.points[: clouds.offsets[20]], clouds.offsets[:21])  # compile / load numba's cache
    runs, single = [], []
    n1 = min(args.single, clouds.n_frames)
    for _ in range(args.runs):
        load0 = os.getloadavg()[0]
        t, c = time.perf_counter(), time.process_time()
        assignment, _ = batch(clouds.points, clouds.offsets)
        runs.append({"frames_per_second": clouds.n_frames / (time.perf_counter() - t),
                     "cpu_frames_per_second": clouds.n_frames / (time.process_time() - c),
                     "load_start": load0, "load_end": os.getloadavg()[0]})
        t, c = time.perf_counter(), time.process_time()
        for f in range(n1):
            one(clouds.frame(f))
        single.append({"frames_per_second": n1 / (time.perf_counter() - t),
                       "cpu_frames_per_second": n1 / (time.process_time() - c)})
    report = {
        "tree": str(Path(mocaplabel.__file__).parent), "model": str(args.model), "clouds": clouds.n_frames,
        "test_subjects": sorted(test), "runs": runs, "one_frame_a_call": single,
        **{f"{what}_{key}_median": float(np.median([r[key] for r in rows]))
           for what, rows in (("batch", runs), ("one_frame_a_call", single))
           for key in ("frames_per_second", "cpu_frames_per_second")},
        "assignment_sha256": hashlib.sha256(np.ascontiguousarray(assignment, dtype=np.int64)).hexdigest(),
        "correct_share": float(((assignment >= 0) & (assignment == clouds.truth)).sum()
                               / max((clouds.truth >= 0).sum(), 1)),
    }
    print(json.dumps(report, indent=1))
    if args.json:
        args.json.write_text(json.dumps(report, indent=1))


if __name__ == "__main__":
    main()
