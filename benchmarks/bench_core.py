"""Full-solver benchmark (issue 2): subject-held-out walkNorm, three seeded splits.

    python benchmarks/bench_core.py [--seeds 0 1 2] [--out artifacts/bench_core.json] [--save-model PATH]

Per split: 12 training subjects, 6 test subjects (by subject id, never by frame). Reports classifier
count and pool size, classifier accuracy on every true test frame and on 10^6 wrong labellings of each
severity 2..15, the search outcome on every test frame (15 shuffled points, with and without 2 ghosts),
node evaluations and single-core frames/s.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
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
from mocaplabel.markers import load_marker_model  # noqa: E402
from mocaplabel.search import strong_accepts  # noqa: E402
from mocaplabel.training import TrainConfig, train  # noqa: E402

DATA = Path(os.environ.get("MOCAPLABEL_DATA", ROOT.parent / "shared" / "data"))


def negatives_accuracy(solver, frames: np.ndarray, per_severity: int, rng: np.random.Generator) -> dict:
    """Rejection rate of wrong labellings made by cyclically shifting s randomly chosen labels."""
    n = frames.shape[1]
    out = {}
    chunk = 200_000
    for sev in range(2, n + 1):
        rejected = 0
        for start in range(0, per_severity, chunk):
            k = min(chunk, per_severity - start)
            src = rng.integers(len(frames), size=k)
            chosen = np.argsort(rng.random((k, n)), axis=1)[:, :sev]
            shift = rng.integers(1, sev, size=k) if sev > 2 else np.ones(k, dtype=np.int64)
            moved = chosen[np.arange(k)[:, None], (np.arange(sev)[None, :] + shift[:, None]) % sev]
            lab = frames[src].copy()
            lab[np.arange(k)[:, None], chosen] = frames[src[:, None], moved]
            rejected += int((~strong_accepts(lab, solver.kinds_, solver.idx_, solver.lo_, solver.hi_)).sum())
        out[sev] = rejected / per_severity
    return out


def search_outcomes(model, frames: np.ndarray, ghosts: int, seed: int) -> dict:
    solver = model.solvers[0]
    clouds = corrupt(frames, np.random.default_rng(seed), n_ghosts=ghosts)
    solver.solve_many(clouds.points[: clouds.offsets[2]], clouds.offsets[:3])  # compile outside timing
    times = []
    for _ in range(3):
        t0 = time.perf_counter()
        sols, nsol, nodes, status = solver.solve_many(clouds.points, clouds.offsets)
        times.append(time.perf_counter() - t0)
    truth = clouds.truth[:, solver.order_]
    right = np.array([any(np.array_equal(sols[f, k], truth[f]) for k in range(nsol[f]))
                      for f in range(clouds.n_frames)])
    exact = wrong = 0
    markers_right = 0
    sweep = {r: [0, 0] for r in (0.0, 0.02, 0.05, 0.1, 0.15, 0.2, 0.3)}

    def outcome(a: np.ndarray, truth: np.ndarray) -> tuple[bool, bool]:
        return bool(np.array_equal(a, truth)), bool(np.any((a >= 0) & (a != truth)))

    for f in range(clouds.n_frames):
        cloud, found = clouds.frame(f), sols[f, : nsol[f]]
        a = solver.decide(cloud, found, model.decide_ratio)
        ok, bad = outcome(a, clouds.truth[f])
        exact, wrong = exact + ok, wrong + bad
        markers_right += int(((a >= 0) & (a == clouds.truth[f])).sum())
        if nsol[f] > 1:  # the decision rule only matters where several labellings are feasible
            for r, tally in sweep.items():
                ok_r, bad_r = outcome(solver.decide(cloud, found, r or 1e-12), clouds.truth[f])
                tally[0] += ok_r - ok
                tally[1] += bad_r - bad
    nf = clouds.n_frames
    return {
        "frames": nf,
        "unique_right": float(((nsol == 1) & right).mean()),
        "right_among_several": float(((nsol > 1) & right).mean()),
        "none": float((nsol == 0).mean()),
        "only_wrong": float(((nsol > 0) & ~right).mean()),
        "labelled_exactly_right": exact / nf,
        "labelled_with_a_wrong_marker": wrong / nf,
        "markers_labelled_right": markers_right / (nf * clouds.truth.shape[1]),
        # decide_ratio -> (exactly right, with a wrong marker); 0 = always take the most typical
        "decide_ratio_sweep": {str(r): [(exact + t[0]) / nf, (wrong + t[1]) / nf] for r, t in sweep.items()},
        "nodes_mean": float(nodes.mean()),
        "nodes_median": float(np.median(nodes)),
        "truncated": float((status > 0).mean()),
        "frames_per_s_median": float(nf / np.median(times)),
    }


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--negatives", type=int, default=1_000_000, help="wrong labellings per severity")
    ap.add_argument("--out", default=str(ROOT / "artifacts" / "bench_core.json"))
    ap.add_argument("--save-model", default=None, help="save the model of the first seed here")
    ap.add_argument("--solver", default="{}", help="JSON of Solver keyword arguments to override")
    args = ap.parse_args()
    mm = load_marker_model("helen-hayes-15")
    files = sorted((DATA / "gait-walknorm").glob("*.c3d"))
    if not files:
        sys.exit(f"no walkNorm trials under {DATA}")
    trials = [read_trial(f) for f in files]
    subjects = sorted({subject_id(t) for t in trials})
    results = []
    for seed in args.seeds:
        rng = np.random.default_rng(seed)
        test_subjects = sorted(rng.choice(subjects, size=6, replace=False).tolist())
        train_trials = [t for t in trials if subject_id(t) not in test_subjects]
        test_trials = [t for t in trials if subject_id(t) in test_subjects]
        t0 = time.time()
        model = train(train_trials, mm, TrainConfig(seed=seed, solver=json.loads(args.solver)), motion="gait")
        fit_s = time.time() - t0
        if args.save_model and seed == args.seeds[0]:
            model.meta["training"]["test_subjects"] = test_subjects
            model_io.save(model, args.save_model)
        solver = model.solvers[0]
        test_frames, _ = labelled_frames(test_trials, mm, step=1)
        test_frames = test_frames[np.isfinite(test_frames).all(axis=(1, 2))]
        res = {
            "seed": seed,
            "solver_overrides": json.loads(args.solver),
            "test_subjects": test_subjects,
            "train_subjects": sorted({subject_id(t) for t in train_trials}),
            "fit_seconds": round(fit_s, 1),
            "classifiers": len(solver.kinds_),
            "pool": int(solver.pool_size_),
            "pool_dropped_by_loso": int(solver.pool_screened_out_),
            "classifiers_by_kind": {f"g{k}": int((solver.kinds_ == k).sum()) for k in range(1, 10)},
            "mining": solver.mining_log_,
            "true_frames_accepted": float(solver.accepts(test_frames).mean()),
            "negatives_rejected_by_severity": negatives_accuracy(solver, test_frames, args.negatives,
                                                                 np.random.default_rng(100 + seed)),
            "no_ghosts": search_outcomes(model, test_frames, 0, 10 + seed),
            "two_ghosts": search_outcomes(model, test_frames, 2, 20 + seed),
        }
        print(json.dumps(res), flush=True)
        results.append(res)
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps({"machine": platform.platform(), "cpus": os.cpu_count(),
                                          "results": results}, indent=1))


if __name__ == "__main__":
    main()
