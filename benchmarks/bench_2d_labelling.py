"""Labelling on reconstructed clouds vs on the true clouds (issue 4 with the issue-2 model).

    python benchmarks/bench_2d_labelling.py [--model mocaplabel/data/gait-helen-hayes-15.model] [--trials 3]

The shipped model's held-out subjects (from its lineage): their 15 Helen Hayes markers filmed by the
simulated 6-camera ring (0.3 px noise, 10 % blob dropout, Poisson(2) spurious blobs per camera and
frame), reconstructed by ``mocaplabel.cameras.reconstruct`` and labelled; the same frames' true clouds
(markers only) labelled as a reference. FA: assignments more than 10 mm from the right marker, over all
assignments. Unlabelled: markers present in the cloud (a candidate within 10 mm) left without a label.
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

from mocaplabel import model_io  # noqa: E402
from mocaplabel.cameras import CaptureNoise, reconstruct, rig_for_trial, simulate_capture  # noqa: E402
from mocaplabel.dataset import subject_id  # noqa: E402
from mocaplabel.io import read_trial  # noqa: E402
from mocaplabel.labelling import Labeller  # noqa: E402

DATA = Path(os.environ.get("MOCAPLABEL_DATA", ROOT.parent / "shared" / "data"))


def score(labeller: Labeller, cloud: np.ndarray, truth: np.ndarray, acc: dict) -> None:
    fl = labeller.label_frame(cloud, vertical_axis=2)
    for m in range(len(truth)):
        present = len(cloud) and np.linalg.norm(cloud - truth[m], axis=1).min() < 10.0
        c = int(fl.assignment[m])
        if c >= 0:
            acc["assigned"] += 1
            acc["wrong"] += bool(np.linalg.norm(cloud[c] - truth[m]) > 10.0)
        elif present:
            acc["unlabelled"] += 1
        acc["present"] += bool(present)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--model", default=str(ROOT / "mocaplabel" / "data" / "gait-helen-hayes-15.model"))
    ap.add_argument("--trials", type=int, default=3)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    model = model_io.load(args.model)
    labeller = Labeller(model)
    held = set(model.meta["training"]["test_subjects"])
    files = [f for f in sorted((DATA / "gait-walknorm").glob("*.c3d"))
             if any(s in f.name for s in held)][: args.trials]
    res = {k: {"assigned": 0, "wrong": 0, "unlabelled": 0, "present": 0} for k in ("true", "reconstructed")}
    ghosts = []
    for f in files:
        trial = read_trial(f)
        pts, vertical = model.marker_model.extract(trial)
        assert vertical == 2
        group = rig_for_trial(pts, n_cameras=6, seed=args.seed)
        cap = simulate_capture(pts, group, CaptureNoise(0.3, 0.1, 0.0, 2.0), seed=args.seed + 1)
        rec = reconstruct(cap, group)
        for t in range(len(rec)):
            ok = np.isfinite(pts[t]).all(axis=1)
            score(labeller, pts[t][ok], pts[t], res["true"])
            cloud = rec[t]
            score(labeller, cloud, pts[t], res["reconstructed"])
            near = np.linalg.norm(cloud[:, None] - pts[t][ok][None], axis=2).min(axis=1) if len(cloud) else []
            ghosts.append(int((np.asarray(near) >= 10.0).sum()))
        print(f.name, subject_id(trial), flush=True)
    out = {"trials": [f.name for f in files], "ghosts_per_frame_mean": float(np.mean(ghosts))}
    for k, v in res.items():
        out[k] = {**v, "FA_pct": 100 * v["wrong"] / max(v["assigned"], 1),
                  "unlabelled_pct": 100 * v["unlabelled"] / max(v["present"], 1)}
    print(json.dumps(out, indent=1))
    (ROOT / "artifacts").mkdir(exist_ok=True)
    (ROOT / "artifacts" / "bench_2d_labelling.json").write_text(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
