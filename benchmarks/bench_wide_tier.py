"""What the full solver's wide tier buys and costs, per cap on the strict classifiers it may fail.

    python benchmarks/bench_wide_tier.py [--seeds 1 2] [--caps 2 3 4 10000]

Per seed: the subject split of ``bench_core.py`` (6 test subjects by ``default_rng(seed).choice``), a
model trained with ``TrainConfig(seed=seed)`` on the other 12, then on every complete test frame: frames
labelled exactly right and frames with a wrong marker, for complete clouds without and with 2 ghosts (what
the tier is for) and with one marker hidden + 1 or 2 ghosts (where it can let a ghost stand in).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from mocaplabel.corruption import corrupt  # noqa: E402
from mocaplabel.dataset import labelled_frames, subject_id  # noqa: E402
from mocaplabel.io import read_trial  # noqa: E402
from mocaplabel.markers import load_marker_model  # noqa: E402
from mocaplabel.training import TrainConfig, train  # noqa: E402

DATA = Path(os.environ.get("MOCAPLABEL_DATA", ROOT.parent / "shared" / "data"))


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--caps", type=int, nargs="+", default=[2, 3, 4, 10_000])
    ap.add_argument("--out", default=str(ROOT / "artifacts" / "bench_wide_tier.json"))
    args = ap.parse_args()
    mm = load_marker_model("helen-hayes-15")
    trials = [read_trial(f) for f in sorted((DATA / "gait-walknorm").glob("*.c3d"))]
    subjects = sorted({subject_id(t) for t in trials})
    results = []
    for seed in args.seeds:
        test_s = sorted(np.random.default_rng(seed).choice(subjects, size=6, replace=False).tolist())
        model = train([t for t in trials if subject_id(t) not in test_s], mm, TrainConfig(seed=seed))
        solver = model.solvers[0]
        frames, _ = labelled_frames([t for t in trials if subject_id(t) in test_s], mm, 1)
        frames = frames[np.isfinite(frames).all(axis=(1, 2))]
        cases = {
            "complete": corrupt(frames, np.random.default_rng(10 + seed)),
            "complete_2_ghosts": corrupt(frames, np.random.default_rng(20 + seed), n_ghosts=2),
            "one_hidden_1_ghost": corrupt(frames, np.random.default_rng(31), n_occluded=1, n_ghosts=1),
            "one_hidden_2_ghosts": corrupt(frames, np.random.default_rng(32), n_occluded=1, n_ghosts=2),
        }
        for cap in args.caps:
            solver.fallback_max_violations = cap
            row = {"seed": seed, "test_subjects": test_s, "cap": cap}
            for name, clouds in cases.items():
                sols, nsol, _, _ = solver.solve_many(clouds.points, clouds.offsets)
                exact = wrong = 0
                for f in range(clouds.n_frames):
                    a = solver.decide(clouds.frame(f), sols[f, : nsol[f]], model.decide_ratio)
                    exact += bool(np.array_equal(a, clouds.truth[f]))
                    wrong += bool(np.any((a >= 0) & (a != clouds.truth[f])))
                row[name] = {"exactly_right": exact / clouds.n_frames,
                             "with_a_wrong_marker": wrong / clouds.n_frames}
            print(json.dumps(row), flush=True)
            results.append(row)
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(results, indent=1))


if __name__ == "__main__":
    main()
