"""Tune trajectory voting (:mod:`mocaplabel.labelling.trajectories`) on validation subjects (issue 15).

For each trial: full-capture clouds that keep their channels (:func:`mocaplabel.captures.capture_clouds`),
the channel vote once, then for every (min_share, min_lead) the channel map's right/wrong markers and,
for the chosen ones, FA/FO of the frames labelled on the mapped channels. The channel of model marker m
is m in these clouds, so a map is checked directly.

    python benchmarks/tune_trajectories.py --model artifacts/captures/hh15-capture.model --seed S \
        --trial walkNorm_NP1010a15.c3d --trial walkNorm_NP1023a03.c3d --trial walkNorm_NP1025a16.c3d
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

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def main() -> None:
    from mocaplabel import model_io
    from mocaplabel.captures import capture_clouds
    from mocaplabel.evaluation import score
    from mocaplabel.io import read_trial
    from mocaplabel.labelling import Labeller, LabellingOptions
    from mocaplabel.labelling.trajectories import channel_votes, label_audited, mapped_assignment
    from tests.conftest import data_path

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--model", type=Path, required=True)
    ap.add_argument("--trial", action="append", required=True)
    ap.add_argument("--occlusions", type=int, default=4)
    ap.add_argument("--ghosts", type=int, default=2)
    ap.add_argument("--step", type=int, default=1)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--vote-frames", type=int, default=24)
    ap.add_argument("--voters", type=int, default=20)
    ap.add_argument("--rank-by", default="typicality")
    ap.add_argument("--rerank", type=int, default=256)
    ap.add_argument("--label", type=json.loads, default=[[0.6, 0.3]],
                    help="JSON list of [min_share, min_lead] to label frames with")
    args = ap.parse_args()
    model = model_io.load(args.model)
    rules = Labeller(model, LabellingOptions(adapt_subject=True)).rules
    n = model.marker_model.n
    for i, name in enumerate(args.trial):
        cl = capture_clouds(read_trial(data_path("gait-walknorm", name)), model.marker_model, i,
                            occlusions=args.occlusions, ghosts=args.ghosts, seed=args.seed, step=args.step)
        t = time.perf_counter()
        votes = channel_votes(model, cl.points, cl.offsets, cl.channels, rules,
                              vote_frames=args.vote_frames, voters=args.voters, rank_by=args.rank_by,
                              rerank=args.rerank)
        t_vote = time.perf_counter() - t
        print(f"{name}: {cl.n_frames} frames, {votes.frames} vote frames in {t_vote:.1f} s, "
              f"load {os.getloadavg()[0]:.1f}")
        share = votes.shares()
        true_col = {int(c): j for j, c in enumerate(votes.channels) if c < n}
        for m, mk in enumerate(model.marker_model.markers):
            order = np.argsort(-share[m])[:3]
            row = ", ".join(f"{'*' if votes.channels[c] == m else ''}{votes.channels[c]}:{share[m, c]:.2f}"
                            for c in order)
            print(f"  {mk:5s} true {share[m, true_col[m]] if m in true_col else float('nan'):.2f} | {row}")
        for ms in (0.4, 0.5, 0.6):
            for ml in (0.2, 0.3, 0.4, 0.5):
                cmap = votes.channel_map(ms, ml)
                right = int((cmap == np.arange(n)).sum())
                wrong = int(((cmap >= 0) & (cmap != np.arange(n))).sum())
                print(f"  map min_share {ms} min_lead {ml}: {right} right, {wrong} wrong")
        for ms, ml in args.label:
            cmap = votes.channel_map(ms, ml)
            t = time.perf_counter()
            a, _, profile, kept = label_audited(model, cl.points, cl.offsets, cl.channels, cmap, rules)
            t_lab = time.perf_counter() - t
            print(f"  label {ms}/{ml}: {json.dumps(score(a, cl.truth)['rates'])} "
                  f"({t_lab:.1f} s, profile {profile.frames if profile else 0})")
            raw = mapped_assignment(cl.offsets, cl.channels, cmap)
            for m in np.flatnonzero(cmap >= 0):
                print(f"    {model.marker_model.markers[m]:5s} {'right' if cmap[m] == m else 'WRONG'} "
                      f"{'' if kept[m] >= 0 else 'withdrawn '}"
                      f"kept {(a[:, m] >= 0).sum()}/{(raw[:, m] >= 0).sum()}")


if __name__ == "__main__":
    main()
