"""Ensemble of mined partial solvers on subject-held-out walkNorm, thesis protocol (issue 3).

Split by subject id (sorted NP10xx): the first 12 subjects train, the last 6 are only ever labelled.
Inside the 12, mining fits candidates on 8 and measures their hit rates on the other 4 (with the same
occlusions + ghosts as the test), so no hit rate is measured on a subject the solver saw.

Stages (each cached in ``artifacts/ensemble/`` so a rerun skips what is done; ``--fresh`` redoes all):
1. full solver on the 12 training subjects (``TrainConfig.fast()`` solver settings);
2. genetic search (checkpoint per generation; an interrupted run resumes where it stopped);
3. ensemble selection + assembly (hit rates re-measured on ``--remeasure`` held-out clouds);
4. evaluation on the 6 test subjects at ``--occlusions``/``--ghosts``: every rule variant, the
   Tables 5.3-5.5 grid, the Figure 5.2 plot, and labelling throughput on one core.

    python benchmarks/bench_ensemble.py --evaluations 120
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("NUMBA_NUM_THREADS", "1")

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
DATA = Path(os.environ.get("MOCAPLABEL_DATA", ROOT.parent / "shared" / "data")) / "gait-walknorm"
OUT = ROOT / "artifacts" / "ensemble"


def load(step: int) -> tuple[list, list, list[str], list[str]]:
    from mocaplabel.dataset import subject_id
    from mocaplabel.io import read_trial

    trials = [read_trial(p) for p in sorted(DATA.glob("*.c3d"))]
    subjects = sorted({subject_id(t) for t in trials})
    train_s, test_s = subjects[:12], subjects[12:]
    train = [t for t in trials if subject_id(t) in train_s]
    test = [t for t in trials if subject_id(t) in test_s]
    return train, test, train_s, test_s


def variants(min_hit: float) -> dict:
    from mocaplabel.model import LabellingRules

    return {
        "thesis (all votes)": LabellingRules(),
        "full check": LabellingRules(full_check=True),
        f"target {min_hit:g}": LabellingRules(min_hit_rate=min_hit),
        f"target {min_hit:g} + full check": LabellingRules(min_hit_rate=min_hit, full_check=True),
        f"target {min_hit:g} + full check + complete": LabellingRules(min_hit_rate=min_hit, full_check=True,
                                                                     complete=True),
        "confidence 0.999 + full check": LabellingRules(min_confidence=0.999, full_check=True),
    }


def mine(args: argparse.Namespace, mm, full, train_trials: list, train_s: list[str], t0: float,
         mined: dict):
    """Stages 2-3: genetic search (resumable) and ensemble assembly; fills ``mined`` for the report."""
    from mocaplabel import model_io
    from mocaplabel.dataset import labelled_frames
    from mocaplabel.mining import (
        GeneticSearch,
        MiningData,
        MiningSettings,
        assemble_model,
        local_evaluator,
        select_ensemble,
    )

    frames, groups = labelled_frames(train_trials, mm, 4)
    data = MiningData.from_frames(frames, groups, train_s[8:], mm.markers)
    settings = MiningSettings(n_frames=3000, occlusions=args.occlusions, ghosts=args.ghosts, seed=args.seed)
    ckpt = OUT / "genetic.json"
    ev = local_evaluator(data, settings)

    def progress(_f: float, msg: str) -> None:
        print(f"[{time.time() - t0:6.0f} s] {msg}", flush=True)

    if ckpt.exists() and not args.fresh:
        ga = GeneticSearch.resume(ckpt, ev, progress=progress, max_evaluations=args.evaluations,
                                  generations=10_000)
    else:
        initial = [] if args.random_start else [(0, 1, 2, x) for x in range(3, mm.n)]
        ga = GeneticSearch(mm.n, args.target, ev, population=args.population, min_size=3, init_sizes=(3, 6),
                           generations=10_000, max_evaluations=args.evaluations, seed=args.seed,
                           initial=initial, checkpoint=ckpt, progress=progress)
    t = time.time()
    ga.run()
    mining_s = time.time() - t
    results = list(ga.results.values())
    chosen = select_ensemble(results, args.target, mm.n, per_marker=args.per_marker, floor=0.5)
    print(f"{len(results)} candidates evaluated, {len(ga.archive)} in the archive, {len(chosen)} chosen")
    t = time.time()
    model = assemble_model(full, chosen, data, settings, remeasure_frames=args.remeasure or None)
    model_io.save(model, OUT / "ensemble.model")
    print(f"assembled in {time.time() - t:.0f} s")

    mined.update({"evaluations": ga.evaluations, "mining_seconds_this_run": round(mining_s, 1),
                  "partial_solvers": [list(r.markers) for r in chosen]})
    return model


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--evaluations", type=int, default=120, help="genetic-search budget (new candidates)")
    ap.add_argument("--population", type=int, default=16)
    ap.add_argument("--target", type=float, default=0.95, help="mining target hit rate")
    ap.add_argument("--per-marker", type=int, default=3)
    ap.add_argument("--random-start", action="store_true",
                    help="random initial population only (default: seeded with pelvis triangle + 1 marker, "
                         "since without the pelvis a limb solver cannot tell left from right)")
    ap.add_argument("--remeasure", type=int, default=0, help="held-out clouds to re-measure hit rates")
    ap.add_argument("--occlusions", type=int, default=4)
    ap.add_argument("--ghosts", type=int, default=2)
    ap.add_argument("--frames", type=int, default=4000, help="test clouds per evaluation cell")
    ap.add_argument("--no-grid", action="store_true")
    ap.add_argument("--temporal", action="store_true", help="also per-frame vs temporal consolidation")
    ap.add_argument("--model", type=Path, help="evaluate this ensemble model instead of mining one")
    ap.add_argument("--fresh", action="store_true")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()

    from mocaplabel import model_io
    from mocaplabel.dataset import labelled_frames
    from mocaplabel.evaluation import evaluate, grid_tables, marker_table, plot_fa_fo
    from mocaplabel.labelling import LabellingOptions
    from mocaplabel.markers import load_marker_model
    from mocaplabel.training import TrainConfig, train

    OUT.mkdir(parents=True, exist_ok=True)
    t0 = time.time()
    mm = load_marker_model("helen-hayes-15")
    train_trials, test_trials, train_s, test_s = load(4)
    print(f"train subjects {train_s}\ntest subjects {test_s}  ({time.time() - t0:.0f} s to read)")

    full_path = OUT / "full.model"
    if args.fresh or not full_path.exists():
        t = time.time()
        model_io.save(train(train_trials, mm, TrainConfig.fast(seed=args.seed)), full_path)
        print(f"full solver trained in {time.time() - t:.0f} s")
    full = model_io.load(full_path)

    def progress(_f: float, msg: str) -> None:
        print(f"[{time.time() - t0:6.0f} s] {msg}", flush=True)

    mined: dict = {}
    if args.model is None:
        model = mine(args, mm, full, train_trials, train_s, t0, mined)
    else:
        model = model_io.load(args.model)
        mined["partial_solvers"] = [[int(m) for m in x.markers_] for x in model.solvers[1:]]

    test_frames, _ = labelled_frames(test_trials, mm, 1)
    report: dict = {"train_subjects": train_s, "test_subjects": test_s, "test_frames": len(test_frames),
                    **mined, "variants": {}}
    for name, rules in variants(args.target).items():
        t = time.time()
        r = evaluate(model, test_frames, occlusions=args.occlusions, ghosts=args.ghosts, n_frames=args.frames,
                     seed=args.seed, options=LabellingOptions.with_rules(rules))
        report["variants"][name] = {**r["rates"], "total": r["total"], "seconds": round(time.time() - t, 1)}
        print(f"{name:36s} FA {r['rates']['fa']:.4%}  FO {r['rates']['fo']:.2%}  missed "
              f"{r['rates']['missed']:.2%}  F1 {r['rates']['f1']:.4f}", flush=True)

    # throughput: labelling only (clouds prepared beforehand), one core
    from mocaplabel.evaluation import make_clouds
    from mocaplabel.labelling import Labeller

    cl = make_clouds(test_frames, occlusions=args.occlusions, ghosts=args.ghosts, n_frames=2000, seed=9)
    best = LabellingOptions(rules={"min_hit_rate": args.target, "full_check": True})
    labeller = Labeller(model, best)
    t = time.perf_counter()
    labeller.label_frames(cl.points, cl.offsets)
    batch_fps = cl.n_frames / (time.perf_counter() - t)
    t = time.perf_counter()
    for f in range(500):
        labeller.label_frame(cl.frame(f))
    frame_fps = 500 / (time.perf_counter() - t)
    report["frames_per_second"] = {"label_frames": round(batch_fps), "label_frame": round(frame_fps)}
    print(f"throughput: label_frames {batch_fps:.0f} frames/s, label_frame {frame_fps:.0f} frames/s")

    if not args.no_grid:
        r = evaluate(model, test_frames, occlusions=args.occlusions, ghosts=args.ghosts, n_frames=args.frames,
                     seed=args.seed, options=best, grid=True, progress=progress)
        report["grid"] = r["grid"]
        report["table_5_3"] = marker_table(r)
        print(marker_table(r))
        print(grid_tables(r))
        plot_fa_fo(r, str(OUT / "fa_fo.png"))
    if args.temporal:
        from mocaplabel.evaluation import evaluate_temporal

        seqs = [labelled_frames([t], mm, 1)[0] for t in test_trials]
        r = evaluate_temporal(model, seqs, occlusions=args.occlusions, ghosts=args.ghosts, options=best)
        report["temporal"] = r
        for k in ("per_frame", "temporal"):
            print(f"{k:10s} FA {r[k]['fa']:.4%}  FO {r[k]['fo']:.2%}  missed {r[k]['missed']:.2%}")
    (OUT / "bench_ensemble.json").write_text(json.dumps(report, indent=1))
    print(f"done in {time.time() - t0:.0f} s; {OUT / 'bench_ensemble.json'}")


if __name__ == "__main__":
    np.seterr(all="ignore")
    main()
