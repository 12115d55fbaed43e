"""Occlusion-tolerant full-solver search vs the partial-solver ensemble, subject-held-out walkNorm (issue 3).

Same split and protocol as ``bench_ensemble.py``: sorted subject ids, the first 12 train, the last 6 are
only ever labelled; test clouds are sampled test frames with k random markers hidden and g ghosts (half
near a real marker, half uniform in the body's box), shuffled.

Stages (cached in ``artifacts/occluded/``; ``--fresh`` redoes them):
1. full solver on the 12 training subjects (``TrainConfig.fast()``), as the ensemble bench;
2. occlusion model: + two-marker classifiers over every pair + ``--rounds`` of occlusion mining on the
   training frames (``mocaplabel.occluded.make_occlusion_model``); also a pairs-only ablation;
3. evaluation at ``--occlusions``/``--ghosts``: typicality ratio, margin and support thresholds (the
   FA-vs-FO curve), the occlusion sweep 1..5, frames/s on one core, search nodes.

    python benchmarks/bench_occluded.py --frames 1000
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("NUMBA_NUM_THREADS", "1")

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "artifacts" / "occluded"


def plot(report: dict, path: Path) -> None:
    """FA vs FO (thesis Figure 5.2 layout): the threshold variants at the main occlusion count, and the
    occlusion sweep 1..5 per rule set."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.5, 4.8), dpi=120)
    rows = [v for name, v in report["variants"].items() if name.startswith("occlusion search")]
    for ratio in sorted({v["rules"]["occlusion_ratio"] for v in rows}):
        same = [v for v in rows if v["rules"]["occlusion_ratio"] == ratio and v["rules"]["min_support"] == 0]
        line = sorted(same, key=lambda v: v["rules"]["min_margin"])
        ax.plot([100 * v["fa"] for v in line], [100 * v["fo"] for v in line], "o-",
                label=f"k={line[0]['occlusions']}, ratio {ratio:g}, min_margin 0..")
    for spec in sorted({c["spec"] for c in report.get("sweep", [])}):
        line = sorted((c for c in report["sweep"] if c["spec"] == spec), key=lambda c: c["occlusions"])
        ax.plot([100 * c["fa"] for c in line], [100 * c["fo"] for c in line], "s--", alpha=0.6,
                label=f"sweep k=1..5, ratio:margin:support {spec}")
    ax.set_xlabel("false assignments (%)")
    ax.set_ylabel("false occlusions (%)")
    ax.set_title("occlusion search, held-out walkNorm, 2 ghosts per frame", fontsize=9)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=6)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def build_occlusion_model(trials: list, marker_model, seed: int = 0, *, full=None, rounds: int = 6,
                          mining_frames: int = 600, max_per_kind: int = 1500, progress=None):
    """This bench's recipe (also bench_verify.py's and validation_model.py's): ``TrainConfig.fast()``
    full solver on ``trials`` (or ``full``, already trained on them), pair classifiers and occlusion
    mining on every 8th frame. Returns the model (hit rates not yet measured under occlusion)."""
    from mocaplabel.dataset import labelled_frames
    from mocaplabel.training import TrainConfig, train
    from mocaplabel.training.occlusion import make_occlusion_model

    model = full if full is not None else train(trials, marker_model, TrainConfig.fast(seed=seed))
    frames, groups = labelled_frames(trials, marker_model, 8)  # TrainConfig.fast() step
    model.solvers[0].max_per_kind = max_per_kind
    return make_occlusion_model(model, frames, groups, progress=progress,
                                mining={"rounds": rounds, "n_frames": mining_frames, "seed": seed})


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--frames", type=int, default=1000, help="test clouds per evaluation cell")
    ap.add_argument("--occlusions", type=int, default=4)
    ap.add_argument("--ghosts", type=int, default=2)
    ap.add_argument("--rounds", type=int, default=6, help="occlusion-mining rounds")
    ap.add_argument("--mining-frames", type=int, default=600)
    ap.add_argument("--max-per-kind", type=int, default=1500, help="feature pool size for occlusion mining")
    ap.add_argument("--variants", nargs="*",
                    default=["0:0:0", "0:0:90", "0:0:110", "0:0.05:0", "0:0.1:0", "0.05:0:0", "0.1:0:0",
                             "0.2:0:0", "0.1:0.02:0", "0.1:0.05:0", "0.1:0.08:0", "0.1:0.1:0", "0.1:0.15:0"],
                    help="occlusion_ratio:min_margin:min_support triples at --occlusions")
    ap.add_argument("--sweep", nargs="*", default=["0:0:0", "0.1:0:0", "0.1:0.08:0"],
                    help="triples for the occlusion sweep 1..5")
    ap.add_argument("--fresh", action="store_true")
    ap.add_argument("--calibrate", action="store_true",
                    help="re-measure a cached occlusion model's hit rates under occlusion (older builds)")
    ap.add_argument("--plot", type=Path, default=OUT / "fa_fo_occluded.png", help="FA vs FO PNG")
    ap.add_argument("--replot", type=Path, help="only draw --plot from an existing report JSON")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    if args.replot:
        plot(json.loads(args.replot.read_text()), args.plot)
        return

    import sys

    sys.path.insert(0, str(ROOT / "benchmarks"))
    from bench_ensemble import load

    from mocaplabel import model_io
    from mocaplabel.dataset import labelled_frames
    from mocaplabel.evaluation import evaluate, make_clouds
    from mocaplabel.labelling import Labeller, LabellingOptions
    from mocaplabel.markers import load_marker_model
    from mocaplabel.model import LabellingRules
    from mocaplabel.occluded import solve_occluded_many
    from mocaplabel.training import TrainConfig, calibrate_occlusion_model, train
    from mocaplabel.training.occlusion import make_occlusion_model

    OUT.mkdir(parents=True, exist_ok=True)
    t0 = time.time()
    mm = load_marker_model("helen-hayes-15")
    train_trials, test_trials, train_s, test_s = load(4)
    full_path, occ_path, pairs_path = OUT / "full.model", OUT / "occlusion.model", OUT / "pairs_only.model"
    if args.fresh or not full_path.exists():
        t = time.time()
        model_io.save(train(train_trials, mm, TrainConfig.fast(seed=args.seed)), full_path)
        print(f"full solver trained in {time.time() - t:.0f} s")
    frames, groups = labelled_frames(train_trials, mm, 8)  # TrainConfig.fast() step
    if args.fresh or not occ_path.exists():
        t = time.time()
        model = build_occlusion_model(train_trials, mm, args.seed, full=model_io.load(full_path),
                                      rounds=args.rounds, mining_frames=args.mining_frames,
                                      max_per_kind=args.max_per_kind,
                                      progress=lambda m: print(f"[{time.time() - t0:5.0f} s] {m}",
                                                               flush=True))
        model.meta["occlusion_mining"]["seconds"] = round(time.time() - t, 1)
        model_io.save(model, occ_path)
        print(f"occlusion model built in {time.time() - t:.0f} s")
        args.calibrate = True
    if args.calibrate:  # what train --occlusion-search does: hit rates of the occlusion search itself
        model = model_io.load(occ_path)
        calibrate_occlusion_model(model, frames, np.random.default_rng(args.seed), n_frames=300)
        model_io.save(model, occ_path)
        print("hit rates under occlusion:", np.round(model.hit_rates[0], 5).tolist())
    if args.fresh or not pairs_path.exists():
        model = model_io.load(full_path)
        make_occlusion_model(model, frames, groups, mining={"rounds": 0})
        model_io.save(model, pairs_path)
    occ, pairs_only, plain = model_io.load(occ_path), model_io.load(pairs_path), model_io.load(full_path)
    base = occ.rules
    test_frames, _ = labelled_frames(test_trials, mm, 1)
    report: dict = {"train_subjects": train_s, "test_subjects": test_s, "test_frames": len(test_frames),
                    "classifiers": {"full": len(plain.solvers[0].kinds_),
                                    "pairs_only": len(pairs_only.solvers[0].kinds_),
                                    "occlusion": len(occ.solvers[0].kinds_)},
                    "occlusion_mining": occ.meta.get("occlusion_mining"), "load_average": os.getloadavg(),
                    "variants": {}}
    print(f"classifiers {report['classifiers']}")

    def run(name: str, model, rules, occlusions: int) -> dict:
        t = time.perf_counter()
        r = evaluate(model, test_frames, occlusions=occlusions, ghosts=args.ghosts, n_frames=args.frames,
                     seed=args.seed, options=LabellingOptions.with_rules(rules))
        dt = time.perf_counter() - t
        row = {**r["rates"], "total": r["total"], "occlusions": occlusions, "rules": rules.to_dict(),
               "frames_per_second_eval": round(r["frames"] / dt)}
        print(f"{name:44s} k={occlusions} FA {row['fa']:.4%}  FO {row['fo']:.2%}  "
              f"missed {row['missed']:.2%}  F1 {row['f1']:.4f}  ({row['frames_per_second_eval']} frames/s)",
              flush=True)
        return row

    k = args.occlusions
    report["variants"]["full solver only (no occlusion search)"] = run(
        "full solver only", plain, LabellingRules(), k)
    report["variants"]["pairs only, no occlusion mining"] = run("pairs only", pairs_only, base, k)
    def rules_of(spec: str) -> LabellingRules:
        ratio, margin, support = spec.split(":")
        return dataclasses.replace(base, occlusion_ratio=float(ratio), min_margin=float(margin),
                                   min_support=int(support))

    def name_of(spec: str) -> str:
        ratio, margin, support = spec.split(":")
        return f"occlusion search, ratio {ratio}, min_margin {margin}, min_support {support}"

    for spec in args.variants:
        report["variants"][name_of(spec)] = run(name_of(spec), occ, rules_of(spec), k)
    sweep = []
    for spec in args.sweep:
        for kk in (1, 2, 3, 4, 5):
            sweep.append({"spec": spec, **run(name_of(spec), occ, rules_of(spec), kk)})
    report["sweep"] = sweep

    # throughput and nodes: labelling only (clouds prepared beforehand), one core
    cl = make_clouds(test_frames, occlusions=k, ghosts=args.ghosts, n_frames=2000, seed=9)
    speed = {}
    for spec in args.sweep:
        labeller = Labeller(occ, LabellingOptions.with_rules(rules_of(spec), adapt_subject=False))
        t = time.perf_counter()
        labeller.label_frames(cl.points, cl.offsets)
        speed[f"label_frames, {name_of(spec)}"] = round(cl.n_frames / (time.perf_counter() - t))
    labeller = Labeller(occ, LabellingOptions.with_rules(base, adapt_subject=False))
    t = time.perf_counter()
    for f in range(300):
        labeller.label_frame(cl.frame(f))
    speed["label_frame (one frame a call)"] = round(300 / (time.perf_counter() - t))
    s0 = occ.solvers[0]
    budget = labeller.settings.node_budget
    _, _, nsol, _, nodes, status = solve_occluded_many(s0, cl.points, cl.offsets, base.max_hidden,
                                                       base.occlusion_labellings, budget)
    report["frames_per_second"] = speed
    report["search"] = {"nodes_median": float(np.median(nodes)), "nodes_p90": float(np.percentile(nodes, 90)),
                        "truncated_nodes": float(((status & 2) > 0).mean()),
                        "truncated_labellings": float(((status & 1) > 0).mean()),
                        "labellings_median": float(np.median(nsol))}
    report["load_average_end"] = os.getloadavg()
    print(f"throughput {speed}; search {report['search']}")
    (OUT / "bench_occluded.json").write_text(json.dumps(report, indent=1))
    plot(report, args.plot)
    print(f"done in {time.time() - t0:.0f} s; {OUT / 'bench_occluded.json'}")


if __name__ == "__main__":
    np.seterr(all="ignore")
    main()
