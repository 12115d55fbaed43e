"""Throughput of the occlusion-tolerant labelling (``occlusion_search``) on one core, and its answers.

Clouds are prepared first (held-out walkNorm test frames as in ``bench_occluded.py``: k markers hidden,
g ghosts, ``make_clouds(..., seed=9)``), then ``Labeller.label_frames`` (what every entry point runs;
``LabellingModel.label_batch`` in a tree from before the Labeller) is timed ``--runs`` times
on them with the model's own rules; the report gives the median frames/s, every run's 1-minute load
average (2 shared cores: other work may run meanwhile), search nodes per frame (median, p90) and the
time of the search kernel alone.

Before/after: ``--tree`` imports ``mocaplabel`` from another source tree (e.g. an old commit unpacked
with ``git archive <rev> mocaplabel | tar -x -C /tmp/before``), ``--save`` writes every frame's final
assignment and its set of maximal labellings (also at ``--extra`` occlusion counts) and ``--compare``
checks two such files frame by frame (the order the labellings are found in may differ):

    mkdir -p /tmp/before && git archive 8c5b39e~1 mocaplabel | tar -x -C /tmp/before  # before the speed-up
    OMP_NUM_THREADS=1 NUMBA_NUM_THREADS=1 python benchmarks/bench_occluded_speed.py --tree /tmp/before \
        --tag before --save /tmp/occ_before.npz
    OMP_NUM_THREADS=1 NUMBA_NUM_THREADS=1 python benchmarks/bench_occluded_speed.py --tag after \
        --save /tmp/occ_after.npz --compare /tmp/occ_before.npz

The model is ``artifacts/occluded/occlusion.model`` as ``bench_occluded.py`` builds it (its rules: ratio
0.1); a frame with more maximal labellings than kept (TRUNCATED_SOLUTIONS) is reported apart, since which
ones are kept depends on the order they are found in while the frame stays unlabelled either way.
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
OUT = ROOT / "artifacts" / "occluded"


def labelling_sets(sols: np.ndarray, nsol: np.ndarray) -> list[np.ndarray]:
    """Per frame, its maximal labellings as rows sorted lexicographically (order-free comparison)."""
    out = []
    for f in range(len(nsol)):
        s = sols[f, : nsol[f]]
        out.append(s[np.lexsort(s.T[::-1])] if len(s) else s)
    return out


def compare(a_path: Path, b_path: Path) -> dict:
    """Frame-by-frame differences between two ``--save`` files: final assignments, labelling sets,
    maximal counts and status bits, per occlusion count."""
    a, b = np.load(a_path), np.load(b_path)
    report = {}
    for key in sorted(k for k in a.files if k.startswith("assign_")):
        k = key.split("_", 1)[1]
        diff_assign = np.flatnonzero((a[f"assign_{k}"] != b[f"assign_{k}"]).any(axis=1))
        sa = labelling_sets(a[f"sols_{k}"], a[f"nsol_{k}"])
        sb = labelling_sets(b[f"sols_{k}"], b[f"nsol_{k}"])
        # more maximal labellings than kept (TRUNCATED_SOLUTIONS): which ones are kept depends on the
        # order they are found in; such a frame is left unlabelled either way
        cut = (a[f"status_{k}"] & 1) & (b[f"status_{k}"] & 1)
        diff_sets = [f for f in range(len(sa)) if not np.array_equal(sa[f], sb[f])]
        report[k] = {"frames": len(sa), "assignment_differs": diff_assign.tolist(),
                     "labellings_differ": [f for f in diff_sets if not cut[f]],
                     "labellings_differ_truncated": [f for f in diff_sets if cut[f]],
                     "best_differs": np.flatnonzero(a[f"best_{k}"] != b[f"best_{k}"]).tolist(),
                     "status_differs": np.flatnonzero(a[f"status_{k}"] != b[f"status_{k}"]).tolist()}
    return report


def labelling_calls(model) -> tuple:
    """(label a batch of canonical clouds, label one cloud, node budget) of the tree under test: the
    Labeller's ``label_frames`` and ``label_frame``, or an older tree's ``label_batch`` and ``label``."""
    try:
        from mocaplabel.labelling import Labeller, LabellingOptions
    except ImportError:  # --tree from before the Labeller
        return model.label_batch, model.label, model.rules.occlusion_nodes
    labeller = Labeller(model, LabellingOptions(adapt_subject=False))
    return labeller.label_frames, labeller.label_frame, labeller.settings.node_budget


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--tree", type=Path, help="import mocaplabel from this source tree (an old version)")
    ap.add_argument("--model", type=Path, default=OUT / "occlusion.model")
    ap.add_argument("--frames", type=int, default=2000)
    ap.add_argument("--occlusions", type=int, default=4)
    ap.add_argument("--ghosts", type=int, default=2)
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--extra", nargs="*", default=["1:300", "5:300"],
                    help="occlusions:frames also labelled for --save (not timed)")
    ap.add_argument("--tag", default="current", help="name of this measurement in the JSON")
    ap.add_argument("--save", type=Path, help="write assignments and maximal labellings (npz)")
    ap.add_argument("--compare", type=Path, help="a --save file to compare this run's answers with")
    ap.add_argument("--json", type=Path, help="report path (default artifacts/occluded/speed_<tag>.json)")
    ap.add_argument("--single", type=int, default=0,
                    help="also time one frame a call (Labeller.label_frame) on the first N clouds (a gRPC "
                         "client's path), --runs times")
    args = ap.parse_args()
    sys.path.insert(0, str((args.tree or ROOT).resolve()))  # this checkout's mocaplabel unless --tree
    sys.path.insert(0, str(ROOT / "benchmarks"))
    from bench_ensemble import load

    import mocaplabel
    from mocaplabel import model_io
    from mocaplabel.dataset import labelled_frames
    from mocaplabel.evaluation import make_clouds
    from mocaplabel.markers import load_marker_model
    from mocaplabel.occluded import solve_occluded_many

    print(f"mocaplabel from {Path(mocaplabel.__file__).parent}", flush=True)
    model = model_io.load(args.model)
    rules = model.rules
    assert rules.occlusion_search, "the model's rules do not use the occlusion search"
    solver = model.solvers[0]
    _, test_trials, _, _ = load(4)
    test_frames, _ = labelled_frames(test_trials, load_marker_model("helen-hayes-15"), 1)
    cells = [(args.occlusions, args.frames)] + [tuple(int(x) for x in s.split(":")) for s in args.extra]
    clouds = {k: make_clouds(test_frames, occlusions=k, ghosts=args.ghosts, n_frames=n, seed=9)
              for k, n in cells}
    cl = clouds[args.occlusions]
    label_batch, label_frame, node_budget = labelling_calls(model)
    label_batch(cl.points[: cl.offsets[20]], cl.offsets[:21])  # compile / load the numba cache

    runs = []
    for _ in range(args.runs):
        load0 = os.getloadavg()[0]
        t = time.perf_counter()
        label_batch(cl.points, cl.offsets)
        dt = time.perf_counter() - t
        runs.append({"frames_per_second": cl.n_frames / dt, "seconds": dt, "load_1min_start": load0,
                     "load_1min_end": os.getloadavg()[0]})
        print(f"  label_batch: {cl.n_frames / dt:7.0f} frames/s  (load {load0:.2f} -> "
              f"{runs[-1]['load_1min_end']:.2f})", flush=True)
    single = []
    for _ in range(args.runs if args.single else 0):
        n1 = min(args.single, cl.n_frames)
        t = time.perf_counter()
        for f in range(n1):
            label_frame(cl.frame(f))
        single.append(n1 / (time.perf_counter() - t))
        print(f"  label, one frame a call: {single[-1]:7.0f} frames/s", flush=True)
    search_s = []
    for _ in range(args.runs):
        t = time.perf_counter()
        _, _, nsol, _, nodes, status = solve_occluded_many(solver, cl.points, cl.offsets, rules.max_hidden,
                                                           rules.occlusion_labellings, node_budget)
        search_s.append(time.perf_counter() - t)
    report = {
        "tag": args.tag, "tree": str(Path(mocaplabel.__file__).parent), "model": str(args.model),
        "clouds": cl.n_frames, "occlusions": args.occlusions, "ghosts": args.ghosts,
        "classifiers": len(solver.kinds_), "rules": rules.to_dict(),
        "frames_per_second_median": float(np.median([r["frames_per_second"] for r in runs])),
        "runs": runs,
        "search_only_frames_per_second_median": float(cl.n_frames / np.median(search_s)),
        "nodes_median": float(np.median(nodes)), "nodes_p90": float(np.percentile(nodes, 90)),
        "nodes_max": int(nodes.max()),
        "truncated_nodes": int(((status & 2) > 0).sum()),
        "truncated_labellings": int(((status & 1) > 0).sum()),
        "labellings_median": float(np.median(nsol)),
        "single_frame_per_second_runs": single,
        "single_frame_per_second_median": float(np.median(single)) if single else None,
    }
    print(f"{args.tag}: label_batch median {report['frames_per_second_median']:.0f} frames/s, search alone "
          f"{report['search_only_frames_per_second_median']:.0f} frames/s; nodes median "
          f"{report['nodes_median']:.0f} p90 {report['nodes_p90']:.0f} max {report['nodes_max']}; truncated "
          f"(nodes/labellings) {report['truncated_nodes']}/{report['truncated_labellings']}", flush=True)

    if args.save or args.compare:
        save = {}
        for k, c in clouds.items():
            assign, _ = label_batch(c.points, c.offsets)
            s, _, ns, b, _, st = solve_occluded_many(solver, c.points, c.offsets, rules.max_hidden,
                                                     rules.occlusion_labellings, node_budget)
            save.update({f"assign_{k}": assign, f"sols_{k}": s, f"nsol_{k}": ns, f"best_{k}": b,
                         f"status_{k}": st})
        path = args.save or Path("/tmp/_occluded_speed_outputs.npz")
        np.savez_compressed(path, **save)
        if args.compare:
            diff = compare(args.compare, path)
            report["compare_with"] = str(args.compare)
            report["differences"] = diff
            for k, d in diff.items():
                print(f"  k={k}: {d['frames']} clouds; assignments differ {len(d['assignment_differs'])}, "
                      f"labelling sets differ {len(d['labellings_differ'])} (+ "
                      f"{len(d['labellings_differ_truncated'])} with more than kept, unlabelled in both), "
                      f"best differs {len(d['best_differs'])}, status differs {len(d['status_differs'])}",
                      flush=True)
    OUT.mkdir(parents=True, exist_ok=True)
    path = args.json or OUT / f"speed_{args.tag}.json"
    path.write_text(json.dumps(report, indent=1))
    print(f"report: {path}")


if __name__ == "__main__":
    np.seterr(all="ignore")
    main()
