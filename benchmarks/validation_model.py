"""The validation occlusion model for tuning temporal-consolidation settings without the test subjects.

``bench_occluded.py`` trains its occlusion model on the first 12 sorted walkNorm subjects and tests on the
last 6 (NP1014 NP1022 NP1023 NP1025 NP1026 NP1027). Settings of ``consolidate_trial`` are chosen instead
on a second model, trained the same way (full solver, pairs, occlusion mining; not its hit-rate
calibration, which consolidation does not read) on every subject but the shipped model's held-out six
(NP1001 NP1005 NP1006 NP1009 NP1010 NP1013) and labelling those six. The test subjects are among that
model's training subjects, so they shape the validation labeller, but none of them is ever labelled
while the settings are tuned:

    python benchmarks/validation_model.py artifacts/occluded/validation.model
    python benchmarks/bench_temporal.py --model artifacts/occluded/validation.model --sweep \\
        --held-out NP1001,NP1005,NP1006,NP1009,NP1010,NP1013 --kinds trajectories
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("NUMBA_NUM_THREADS", "1")

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))
from bench_occluded import build_occlusion_model  # noqa: E402
from bench_temporal import DATA, HELD_OUT  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("out", type=Path)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()

    from mocaplabel import model_io
    from mocaplabel.dataset import subject_id
    from mocaplabel.io import read_trial
    from mocaplabel.markers import load_marker_model

    t0 = time.time()
    trials = [read_trial(p) for p in sorted(DATA.glob("*.c3d"))]
    train_trials = [t for t in trials if subject_id(t) not in HELD_OUT]
    mm = load_marker_model("helen-hayes-15")
    model = build_occlusion_model(train_trials, mm, args.seed)  # bench_occluded.py's recipe
    args.out.parent.mkdir(parents=True, exist_ok=True)
    model_io.save(model, args.out)
    print(f"{args.out}: trained on {len({subject_id(t) for t in train_trials})} subjects in "
          f"{time.time() - t0:.0f} s")


if __name__ == "__main__":
    main()
