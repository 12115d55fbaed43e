"""Whole captures (issue 15): a model's markers labelled inside clouds that hold every physical marker.

Subject-held-out walkNorm: models trained on the eight subjects of ``tests/conftest.py`` TRAIN_TRIALS,
labelled on held-out subjects' trials (default: HELD_OUT_TRIALS, NP1022 and NP1026; ``--all-held-out``:
every trial of a subject not trained on). Each frame is a full-capture cloud
(:func:`mocaplabel.captures.capture_clouds`): every physical marker of the trial (62-80; model outputs
and ``*N`` channels left out), ``--occlusions`` of the model's own markers hidden, ``--ghosts`` ghosts,
shuffled; seed ``seed * 1000 + trial index``. Two answers per model, pooled over the trials' frames:
- frame-isolated: ``LabellingModel.label_batch`` (what gRPC ``LabelFrame`` uses), with frames/s;
- whole trial, adapted to the subject, frames re-shuffled (no channel identity): ``label_sequence``;
- whole trial as a C3D upload carries it (each point keeps its ``*N`` channel across frames, a hidden
  marker is a gap): ``label_sequence(channels=...)``, what ``label_trial`` (``label``/REST/jobs) runs,
  i.e. trajectory voting (:mod:`mocaplabel.labelling.trajectories`) on full captures.
FA = wrong / assigned, FO = false occlusions / unassigned (thesis §5.1), model markers only.

    python benchmarks/bench_captures.py --train helen-hayes-15 -o artifacts/captures/hh15.model
    python benchmarks/bench_captures.py --model artifacts/captures/hh15.model [--plain OTHER.model]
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


def held_out(all_held_out: bool) -> list[str]:
    from tests.conftest import DATA, HELD_OUT_TRIALS, TRAIN_TRIALS

    if not all_held_out:
        return list(HELD_OUT_TRIALS)
    train_subjects = {n.split("_")[1][:6] for n in TRAIN_TRIALS}
    return sorted(p.name for p in (DATA / "gait-walknorm").glob("walkNorm_*.c3d")
                  if p.name.split("_")[1][:6] not in train_subjects)


def train_model(marker_model: str, out: Path, fast: bool) -> None:
    from mocaplabel import model_io
    from mocaplabel.io import read_trial
    from mocaplabel.markers import load_marker_model
    from mocaplabel.training import TrainConfig, train
    from tests.conftest import TRAIN_TRIALS, data_path

    trials = [read_trial(data_path("gait-walknorm", n)) for n in TRAIN_TRIALS]
    config = TrainConfig.fast(occlusion_search=True) if fast else TrainConfig()
    t = time.time()
    model = train(trials, load_marker_model(marker_model), config)
    out.parent.mkdir(parents=True, exist_ok=True)
    model_io.save(model, out)
    parts = model.parts or [model]  # a model by body part: one solver per part
    print(f"trained {out} on {len(trials)} trials in {time.time() - t:.0f} s "
          f"({'+'.join(str(len(p.solvers[0].kinds_)) for p in parts)} classifiers, "
          f"{'+'.join(str(p.marker_model.n) for p in parts)} markers)")


def measure(model_path: Path, trials: list[str], occlusions: int, ghosts: int, seed: int, step: int,
            rules: dict | None = None, answers: tuple[str, ...] = ("isolated", "shuffled", "trajectories"),
            trajectory_options: dict | None = None) -> dict:
    from mocaplabel import model_io
    from mocaplabel.captures import capture_clouds
    from mocaplabel.evaluation import score
    from mocaplabel.io import read_trial
    from mocaplabel.labelling import Labeller, LabellingOptions
    from tests.conftest import data_path

    model = model_io.load(model_path)
    if trajectory_options:  # a diagnostic: trajectory voting with these settings
        import functools

        from mocaplabel.labelling import labeller, trajectories

        labeller.label_trajectories = functools.partial(trajectories.label_trajectories, **trajectory_options)
    if rules:  # a diagnostic: the model's rules with these fields changed
        import dataclasses

        for part in model.parts or [model]:
            part.rules = dataclasses.replace(part.rules, **rules)
    isolated = Labeller(model, LabellingOptions(adapt_subject=False))
    can_adapt = all(p.subject_prior is not None for p in (model.parts or [model]))
    adapted = Labeller(model, LabellingOptions(adapt_subject=True)) if can_adapt else None
    iso, whole, traj, truth, points, votes = [], [], [], [], [], []
    t_iso = t_whole = t_traj = 0.0
    for i, name in enumerate(trials):
        cl = capture_clouds(read_trial(data_path("gait-walknorm", name)), model.marker_model, i,
                            occlusions=occlusions, ghosts=ghosts, seed=seed, step=step)
        if "isolated" in answers:
            t = time.perf_counter()
            a, _ = isolated.label_frames(cl.points, cl.offsets)
            t_iso += time.perf_counter() - t
            iso.append(a)
        if adapted is not None and "shuffled" in answers:
            t = time.perf_counter()
            whole.append(adapted.label_sequence(cl.points, cl.offsets)[0])
            t_whole += time.perf_counter() - t
        if adapted is not None and "trajectories" in answers:
            t, cpu = time.perf_counter(), time.process_time()
            a, _, summary = adapted.label_sequence(cl.points, cl.offsets, channels=cl.channels)
            t_traj += time.perf_counter() - t
            cpu = time.process_time() - cpu
            traj.append(a)
            # marker m's own channel is m in these clouds; no map: no vote frame could vote
            cmap = np.array(summary.get("channel_map", np.full(model.marker_model.n, -1)))
            keys = ("vote_frames", "vote_searched", "first_round_markers", "pinned_rounds", "mapped_markers",
                    "frames")
            votes.append({**{k: summary.get(k) for k in keys}, "cpu_seconds": round(cpu, 2),
                          "wrong_channels": int(((cmap >= 0) & (cmap != np.arange(len(cmap)))).sum())})
        truth.append(cl.truth)
        points.append(np.diff(cl.offsets))
    tr = np.concatenate(truth)
    frames = len(tr)
    pts = np.concatenate(points)
    out = {"model": str(model_path), "rules_changed": rules or {},
           "trajectory_options": trajectory_options or {}, "markers": model.marker_model.n,
           "trials": trials, "frames": frames,
           "points_per_frame": [int(pts.min()), int(np.median(pts)), int(pts.max())],
           "occlusions": occlusions, "ghosts": ghosts, "seed": seed, "step": step,
           "load_average": os.getloadavg()}
    if iso:
        out["frame_isolated"] = {**score(np.concatenate(iso), tr)["rates"],
                                 "frames_per_s": round(frames / t_iso)}
    if model.parts:  # each body part's own FA/FO, on its columns of the merged answer
        cols = isolated.columns
        names = [p.marker_model.name for p in model.parts]
        for key, got in (("frame_isolated", iso), ("whole_trial_trajectories", traj)):
            if got:
                a = np.concatenate(got)
                out.setdefault("parts", {})[key] = {
                    n: {**score(a[:, c], tr[:, c])["rates"], **score(a[:, c], tr[:, c])["total"]}
                    for n, c in zip(names, cols, strict=True)}
    if whole:
        out["whole_trial_adapted"] = {**score(np.concatenate(whole), tr)["rates"],
                                      "frames_per_s": round(frames / t_whole)}
    if traj:
        sc = score(np.concatenate(traj), tr)
        out["whole_trial_trajectories"] = {**sc["rates"], **sc["total"],
                                           "frames_per_s": round(frames / t_traj),
                                           "seconds": round(t_traj, 2), "per_trial": votes}
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--train", metavar="MARKER_MODEL", help="train a model on TRAIN_TRIALS first")
    ap.add_argument("--fast", action="store_true", help="with --train: TrainConfig.fast + occlusion search")
    ap.add_argument("-o", "--output", type=Path, help="with --train: where to write the model")
    ap.add_argument("--model", type=Path, action="append", default=[], help="model(s) to measure")
    ap.add_argument("--all-held-out", action="store_true")
    ap.add_argument("--trial", action="append", help="these trials instead (e.g. a validation subject's)")
    ap.add_argument("--answers", default="isolated,shuffled,trajectories",
                    help="comma-separated answers to measure (default all three)")
    ap.add_argument("--occlusions", type=int, default=4)
    ap.add_argument("--ghosts", type=int, default=2)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--step", type=int, default=1, help="every step-th frame of each trial")
    ap.add_argument("--json", type=Path, help="append the results here")
    ap.add_argument("--rules", type=json.loads, default=None,
                    help="diagnostic: JSON of labelling rules to change, e.g. "
                         "'{\"occlusion_labellings\": 32768}'")
    ap.add_argument("--trajectory-options", type=json.loads, default=None,
                    help="diagnostic: JSON of label_trajectories keywords, e.g. "
                         "'{\"vote_frames\": 12, \"nodes\": 200000}'")
    ap.add_argument("--conflict", choices=("drop", "confidence"), default=None,
                    help="models by body part: a point two parts claim is dropped or kept by confidence")
    args = ap.parse_args()
    if args.conflict:
        from mocaplabel.labelling import parts

        parts.CONFLICT = args.conflict
    if args.train:
        train_model(args.train, args.output, args.fast)
    trials = args.trial or held_out(args.all_held_out)
    for path in args.model:
        res = measure(path, trials, args.occlusions, args.ghosts, args.seed, args.step, args.rules,
                      tuple(args.answers.split(",")), args.trajectory_options)
        print(json.dumps(res))
        if args.json:
            with args.json.open("a") as fh:
                fh.write(json.dumps(res) + "\n")


if __name__ == "__main__":
    main()
