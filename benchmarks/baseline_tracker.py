"""The baseline a user would write instead of a labeller: a frame-to-frame tracker (issue 3, item 5).

Seeded with the true positions of every marker at frame 0 (more than a user gets), it predicts each
marker with constant velocity, assigns candidates by the Hungarian method on distance to the prediction,
and refuses matches beyond a gate. ``--widen`` grows the gate with every frame a marker stays missing
(``gate * (1 + missing)``), which finds lost markers again at the price of grabbing ghosts.

Same protocol as ``bench_ensemble.py``: the 6 test subjects of walkNorm (sorted NP10xx, last 6), every
frame of every trial in time order, k markers hidden and g ghosts added per frame, candidates shuffled.

    python benchmarks/baseline_tracker.py --gate 20 [--widen]
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

import numpy as np
from scipy.optimize import linear_sum_assignment

ROOT = Path(__file__).resolve().parents[1]
DATA = Path(os.environ.get("MOCAPLABEL_DATA", ROOT.parent / "shared" / "data")) / "gait-walknorm"


def track(points: np.ndarray, offsets: np.ndarray, start: np.ndarray, gate: float, widen: bool = False,
          ) -> np.ndarray:
    """(F, n) candidate index per marker per frame (-1 = not found) for one trial's clouds in time order;
    ``start`` (n, 3) true positions at frame 0."""
    n = start.shape[0]
    pos = start.astype(float).copy()
    vel = np.zeros((n, 3))
    missing = np.zeros(n, dtype=np.int64)
    out = np.full((len(offsets) - 1, n), -1, dtype=np.int64)
    for f in range(len(offsets) - 1):
        cloud = points[offsets[f]:offsets[f + 1]]
        pred = pos + vel * (missing + 1)[:, None]
        if len(cloud):
            d = np.linalg.norm(pred[:, None, :] - cloud[None, :, :], axis=2)
            limit = gate * (1.0 + missing) if widen else np.full(n, gate)
            cost = np.where(d < limit[:, None], d, 1e9)
            rows, cols = linear_sum_assignment(cost)
            ok = cost[rows, cols] < 1e9
            rows, cols = rows[ok], cols[ok]
        else:
            rows = cols = np.zeros(0, dtype=np.int64)
        found = np.zeros(n, dtype=bool)
        found[rows] = True
        new = np.zeros((n, 3))
        new[rows] = cloud[cols]
        out[f, rows] = cols
        vel[found] = (new[found] - pos[found]) / (missing[found] + 1)[:, None]
        pos[found] = new[found]
        missing[found] = 0
        missing[~found] += 1
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--gate", type=float, default=20.0, help="mm")
    ap.add_argument("--widen", action="store_true", help="widen the gate while a marker is missing")
    ap.add_argument("--occlusions", type=int, default=4)
    ap.add_argument("--ghosts", type=int, default=2)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", type=Path, help="write the report here")
    args = ap.parse_args()

    from mocaplabel.corruption import corrupt
    from mocaplabel.dataset import labelled_frames, subject_id
    from mocaplabel.evaluation import score
    from mocaplabel.io import read_trial
    from mocaplabel.markers import load_marker_model

    mm = load_marker_model("helen-hayes-15")
    trials = [read_trial(p) for p in sorted(DATA.glob("*.c3d"))]
    test_s = sorted({subject_id(t) for t in trials})[12:]
    rng = np.random.default_rng(args.seed)
    assignments, truths = [], []
    t0 = time.perf_counter()
    n_frames = 0
    for t in (t for t in trials if subject_id(t) in test_s):
        frames, _ = labelled_frames([t], mm, 1)
        clouds = corrupt(frames, rng, n_occluded=args.occlusions, n_ghosts=args.ghosts)
        assignments.append(track(clouds.points, clouds.offsets, frames[0], args.gate, args.widen))
        truths.append(clouds.truth)
        n_frames += clouds.n_frames
    seconds = time.perf_counter() - t0
    s = score(np.concatenate(assignments), np.concatenate(truths))
    r = s["rates"]
    print(f"tracker gate {args.gate:g} mm{' widening' if args.widen else ''}: {n_frames} frames of {test_s}, "
          f"{args.occlusions} occlusions + {args.ghosts} ghosts: FA {r['fa']:.4%}  FO {r['fo']:.2%}  "
          f"missed {r['missed']:.2%}  F1 {r['f1']:.4f}  ({n_frames / seconds:.0f} frames/s)")
    if args.json:
        args.json.write_text(json.dumps({"gate": args.gate, "widen": args.widen, "frames": n_frames,
                                         "test_subjects": test_s, **s}, indent=1))


if __name__ == "__main__":
    main()
