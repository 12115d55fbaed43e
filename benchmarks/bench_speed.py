"""Full-solver speed and the several-labellings decision, on the shipped model's held-out subjects.

    python benchmarks/bench_speed.py [--model mocaplabel/data/gait-helen-hayes-15.model] [--repeats 5]

Frames: every frame of the test subjects recorded in the model's lineage (never seen in training),
15 shuffled points, with and without 2 ghosts. Reports wall-clock and CPU-time frames/s of one thread
(CPU time is the steadier figure on a shared machine), and, for frames with several feasible
labellings, how the ``decide_ratio`` of the most-typical rule trades exact labellings for wrong ones;
and, with one marker hidden, how often the full solver lets a ghost stand in for it (strict tier alone
and with the wide tier).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from mocaplabel import model_io  # noqa: E402
from mocaplabel.corruption import corrupt  # noqa: E402
from mocaplabel.dataset import labelled_frames, subject_id  # noqa: E402
from mocaplabel.io import read_trial  # noqa: E402

DATA = Path(os.environ.get("MOCAPLABEL_DATA", ROOT.parent / "shared" / "data"))


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--model", default=str(ROOT / "mocaplabel" / "data" / "gait-helen-hayes-15.model"))
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args()
    model = model_io.load(args.model)
    solver = model.solvers[0]
    test = set(model.meta["training"]["test_subjects"])
    trials = [t for t in (read_trial(f) for f in sorted((DATA / "gait-walknorm").glob("*.c3d")))
              if subject_id(t) in test]
    frames, _ = labelled_frames(trials, model.marker_model, 1)
    frames = frames[np.isfinite(frames).all(axis=(1, 2))]
    out = {"model": args.model, "test_subjects": sorted(test), "frames": len(frames),
           "load_average": os.getloadavg()}
    for ghosts in (0, 2):
        clouds = corrupt(frames, np.random.default_rng(40 + ghosts), n_ghosts=ghosts)
        solver.solve_many(clouds.points[: clouds.offsets[3]], clouds.offsets[:4])
        wall, cpu = [], []
        for _ in range(args.repeats):
            w0, c0 = time.perf_counter(), time.process_time()
            sols, nsol, nodes, _ = solver.solve_many(clouds.points, clouds.offsets)
            wall.append(time.perf_counter() - w0)
            cpu.append(time.process_time() - c0)
        res = {"fps_wall_median": len(frames) / float(np.median(wall)),
               "fps_cpu_median": len(frames) / float(np.median(cpu)),
               "nodes_median": float(np.median(nodes)), "nodes_mean": float(nodes.mean())}
        for ratio in (0.0, 0.02, 0.05, 0.1, 0.15, 0.2, 0.3):
            exact = wrong = 0
            for f in range(clouds.n_frames):
                a = solver.decide(clouds.frame(f), sols[f, : nsol[f]], ratio)
                exact += bool(np.array_equal(a, clouds.truth[f]))
                wrong += bool(np.any((a >= 0) & (a != clouds.truth[f])))
            res[f"ratio_{ratio}"] = {"exactly_right": exact / clouds.n_frames,
                                     "with_a_wrong_marker": wrong / clouds.n_frames}
        out[f"ghosts_{ghosts}"] = res
        print(json.dumps({f"ghosts_{ghosts}": res}), flush=True)
    # what the wide tier costs when a marker is hidden: a full labelling then needs a ghost in its place
    for ghosts in (1, 2):
        clouds = corrupt(frames, np.random.default_rng(30 + ghosts), n_occluded=1, n_ghosts=ghosts)
        res = {}
        for tier, fallback in (("strict", False), ("with_wide_tier", True)):
            sols, nsol, _, _ = solver.solve_many(clouds.points, clouds.offsets, fallback=fallback)
            wrong = sum(bool(np.any((a >= 0) & (a != clouds.truth[f])))
                        for f in np.flatnonzero(nsol > 0)
                        for a in [solver.decide(clouds.frame(f), sols[f, : nsol[f]], model.decide_ratio)])
            res[tier] = {"with_a_wrong_marker": wrong / clouds.n_frames}
        out[f"one_hidden_{ghosts}_ghosts"] = res
        print(json.dumps({f"one_hidden_{ghosts}_ghosts": res}), flush=True)
    path = ROOT / "artifacts" / "bench_speed.json"
    path.parent.mkdir(exist_ok=True)
    path.write_text(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
