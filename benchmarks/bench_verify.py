"""Per-marker verification (``mocaplabel.verify``) of the occlusion search, subject-held-out walkNorm.

Split and protocol as ``bench_occluded.py`` / ``bench_ensemble.py``: sorted subject ids, the first 12
train, the last 6 (NP1014 NP1022 NP1023 NP1025 NP1026 NP1027) are only ever labelled; 1,000 sampled test
frames per cell with k random markers hidden and 2 ghosts (half near, half uniform), seed 0, the same
clouds as ``bench_occluded.py``.

The threshold is chosen on the training side only:
1. validation: a model built exactly like the test one (``TrainConfig.fast()`` full solver, pairs,
   6 rounds of occlusion mining) on the first 8 training subjects, its verifier fitted on those 8, and
   ``--val-frames`` clouds of the other 4 (NP1010-NP1013) labelled at 4 + 2; ``max_deviation`` = the
   threshold with the lowest validation FA among those with validation FO <= ``--fo-bar`` (ties: the
   larger threshold);
2. test: the verifier refitted on all 12 training subjects for ``artifacts/occluded/occlusion.model``
   (built by ``bench_occluded.py``; run it first), every threshold measured once on the test subjects
   at 4 + 2 (the FA-vs-FO curve), then the occlusion sweep 1..5 at the chosen one through
   ``mocaplabel.evaluation.evaluate`` (the rules path that label/REST/gRPC use).
The verified model is written to ``artifacts/verify/occlusion_verified.model``.

    python benchmarks/bench_occluded.py --frames 1000   # once: the occlusion model
    python benchmarks/bench_verify.py
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("NUMBA_NUM_THREADS", "1")

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "artifacts" / "verify"
THRESHOLDS = (-7.0, -6.0, -5.5, -5.0, -4.5, -4.0, -3.5, -3.0, -2.5, -2.0, -1.0, 0.0, 2.0)


def deviations(model, clouds, assignment: np.ndarray) -> np.ndarray:
    """(F, n_model) each assigned marker's deviation (NaN elsewhere)."""
    from mocaplabel.verify import marker_deviations

    s = model.solvers[0]
    return np.array([marker_deviations(model.verifier, s, clouds.frame(f), assignment[f])
                     for f in range(clouds.n_frames)])


def label_frames(model, rules, clouds):
    """``Labeller.label_frames`` (what every entry point runs) with exactly ``rules``."""
    from mocaplabel.labelling import Labeller, LabellingOptions

    return Labeller(model, LabellingOptions.with_rules(rules, adapt_subject=False)).label_frames(
        clouds.points, clouds.offsets)


def curve(model, clouds, base, thresholds) -> list[dict]:
    """FA/FO/missed/F1 per threshold through the Labeller (``label_frames`` with ``verify_markers`` at
    each ``max_deviation``): the rule drops markers and, where the search found several maximal
    labellings of which only some pass, takes the markers those agree on, so it is not one threshold
    applied to one labelling."""
    from mocaplabel.evaluation import score

    rows = []
    for thr in (None, *thresholds):
        rules = base if thr is None else dataclasses.replace(base, verify_markers=True, max_deviation=thr)
        a, _ = label_frames(model, rules, clouds)
        r = score(a, clouds.truth)
        rows.append({"max_deviation": thr, **r["rates"], "wrong": r["total"]["wrong"],
                     "assigned": r["total"]["assigned"]})
    return rows


def show(title: str, rows: list[dict]) -> None:
    print(f"\n{title}\n| max_deviation | FA | FO | missed | F1 | wrong / assigned |")
    print("|---|---|---|---|---|---|")
    for r in rows:
        name = "off" if r["max_deviation"] is None else f"{r['max_deviation']:g}"
        print(f"| {name} | {r['fa']:.3%} | {r['fo']:.1%} | {r['missed']:.1%} | {r['f1']:.3f} | "
              f"{r['wrong']} / {r['assigned']} |", flush=True)


def plot(report: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.5, 4.8), dpi=120)
    for key, style in (("validation", "o:"), ("test", "o-")):
        rows = report[key]["curve"]
        lo, hi = rows[1]["max_deviation"], rows[-1]["max_deviation"]
        ax.plot([100 * r["fa"] for r in rows[1:]], [100 * r["fo"] for r in rows[1:]], style,
                label=f"{key}: ratio 0.1 + max_deviation {lo:g}..{hi:g}")
        ax.plot([100 * rows[0]["fa"]], [100 * rows[0]["fo"]], "x", ms=9, color=ax.lines[-1].get_color(),
                label=f"{key}: ratio 0.1, verification off")
    for name, r in report["test"].get("reference", {}).items():
        ax.plot([100 * r["fa"]], [100 * r["fo"]], "^", label=f"test: {name}")
    sweep = report["test"].get("sweep", [])
    if sweep:
        ax.plot([100 * c["verified"]["fa"] for c in sweep], [100 * c["verified"]["fo"] for c in sweep], "s--",
                alpha=0.6, label=f"test sweep k=1..5, max_deviation {report['chosen']:g}")
        ax.plot([100 * c["base"]["fa"] for c in sweep], [100 * c["base"]["fo"] for c in sweep], "d--",
                alpha=0.6, label="test sweep k=1..5, verification off")
    ax.axvline(0.05, color="grey", lw=0.8)
    ax.axhline(25, color="grey", lw=0.8)
    ax.set_xscale("symlog", linthresh=0.05)
    ax.set_xlabel("false assignments (%)")
    ax.set_ylabel("false occlusions (%)")
    ax.set_title("per-marker verification, held-out walkNorm, 2 ghosts per frame (k=4 unless said)",
                 fontsize=8)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=6)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--frames", type=int, default=1000, help="test clouds per cell")
    ap.add_argument("--val-frames", type=int, default=3000, help="validation clouds (4 + 2)")
    ap.add_argument("--fo-bar", type=float, default=0.25, help="validation FO allowed when choosing")
    ap.add_argument("--rank", type=int, default=10)
    ap.add_argument("--shrinkage", type=float, default=0.3)
    ap.add_argument("--between", type=float, default=3.0, help="weight of the between-subject variance")
    ap.add_argument("--fresh", action="store_true", help="rebuild the validation model")
    ap.add_argument("--plot", type=Path, default=ROOT / "benchmarks" / "results" / "fafo_verify.png")
    ap.add_argument("--replot", type=Path, help="only draw --plot from an existing report JSON")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    if args.replot:
        plot(json.loads(args.replot.read_text()), args.plot)
        return

    sys.path.insert(0, str(ROOT / "benchmarks"))
    from bench_ensemble import load
    from bench_occluded import build_occlusion_model

    from mocaplabel import model_io
    from mocaplabel.dataset import labelled_frames, subject_id
    from mocaplabel.evaluation import evaluate, make_clouds, score
    from mocaplabel.labelling import LabellingOptions
    from mocaplabel.markers import load_marker_model
    from mocaplabel.verify import fit_verifier

    OUT.mkdir(parents=True, exist_ok=True)
    t0 = time.time()
    mm = load_marker_model("helen-hayes-15")
    train_trials, test_trials, train_s, test_s = load(4)
    fit_s, val_s = train_s[:8], train_s[8:]
    fit_trials = [t for t in train_trials if subject_id(t) in fit_s]
    val_trials = [t for t in train_trials if subject_id(t) in val_s]
    report: dict = {"fit_subjects": fit_s, "validation_subjects": val_s, "test_subjects": test_s,
                    "rank": args.rank, "shrinkage": args.shrinkage, "between": args.between,
                    "load_average": os.getloadavg()}

    # 1. validation model (same recipe as the test model, 8 subjects)
    val_path = OUT / "val_occlusion.model"
    if args.fresh or not val_path.exists():
        t = time.time()
        model_io.save(build_occlusion_model(fit_trials, mm, args.seed), val_path)
        print(f"validation model built in {time.time() - t:.0f} s")
    val_model = model_io.load(val_path)
    val_model.verifier = fit_verifier(val_model.solvers[0], *labelled_frames(fit_trials, mm, 2),
                                      rank=args.rank, shrinkage=args.shrinkage, between=args.between)
    val_frames, _ = labelled_frames(val_trials, mm, 1)
    cl = make_clouds(val_frames, occlusions=4, ghosts=2, n_frames=args.val_frames, seed=args.seed)
    base = val_model.rules
    rows = curve(val_model, cl, base, THRESHOLDS)
    show(f"validation: {val_s}, {cl.n_frames} clouds, 4 + 2 (model of {fit_s})", rows)
    ok = [r for r in rows[1:] if r["fo"] <= args.fo_bar]
    if not ok:
        raise SystemExit(f"no threshold keeps validation FO <= {args.fo_bar:.0%}")
    chosen = min(ok, key=lambda r: (r["fa"], -r["max_deviation"]))["max_deviation"]
    print(f"chosen on validation: max_deviation {chosen:g}  ({time.time() - t0:.0f} s)")
    report["validation"] = {"clouds": cl.n_frames, "curve": rows}
    report["chosen"] = chosen

    # 2. test: the 12-subject occlusion model with a verifier fitted on its 12 training subjects
    occ = model_io.load(ROOT / "artifacts" / "occluded" / "occlusion.model")
    t = time.time()
    occ.verifier = fit_verifier(occ.solvers[0], *labelled_frames(train_trials, mm, 2), rank=args.rank,
                                shrinkage=args.shrinkage, between=args.between)
    report["verifier_fit_seconds"] = round(time.time() - t, 1)
    base = occ.rules
    verified = dataclasses.replace(base, verify_markers=True, max_deviation=chosen)
    occ.rules = verified
    occ.meta["labelling_rules"] = verified.to_dict()
    occ.meta["verifier"] = {"subjects": train_s, "frames_step": 2, "rank": args.rank,
                            "shrinkage": args.shrinkage, "between": args.between,
                            "max_deviation_chosen_on": val_s}
    model_io.save(occ, OUT / "occlusion_verified.model")
    test_frames, _ = labelled_frames(test_trials, mm, 1)
    cl = make_clouds(test_frames, occlusions=4, ghosts=2, n_frames=args.frames, seed=args.seed)
    a, _ = label_frames(occ, base, cl)
    t = time.perf_counter()
    deviations(occ, cl, a)
    ms = 1000 * (time.perf_counter() - t) / cl.n_frames
    rows = curve(occ, cl, base, THRESHOLDS)
    show(f"test: {test_s}, {cl.n_frames} clouds, 4 + 2", rows)
    reference = {}
    for name, rules in (("ratio 0.1 + min_margin 0.05", dataclasses.replace(base, min_margin=0.05)),):
        ref, _ = label_frames(occ, rules, cl)
        reference[name] = score(ref, cl.truth)["rates"]
    report["test"] = {"clouds": cl.n_frames, "curve": rows, "reference": reference,
                      "verify_ms_per_frame": round(ms, 2)}
    print(f"reference {reference}\nverification {ms:.2f} ms/frame")

    # evaluate (what `mocaplabel eval` runs) gives the same answer as label_frames with the rule
    r = evaluate(occ, test_frames, occlusions=4, ghosts=2, n_frames=args.frames, seed=args.seed,
                 options=LabellingOptions.with_rules(verified))
    row = next(x for x in rows[1:] if x["max_deviation"] == chosen)
    same = r["total"]["wrong"] == row["wrong"] and r["total"]["assigned"] == row["assigned"]
    assert same, (r["total"], row)

    sweep = []
    for k in (1, 2, 3, 4, 5):
        cell = {"occlusions": k}
        for key, rules in (("base", base), ("verified", verified)):
            res = evaluate(occ, test_frames, occlusions=k, ghosts=2, n_frames=args.frames, seed=args.seed,
                           options=LabellingOptions.with_rules(rules))
            cell[key] = {**res["rates"], "wrong": res["total"]["wrong"], "assigned": res["total"]["assigned"]}
        sweep.append(cell)
        b, v = cell["base"], cell["verified"]
        print(f"k={k}: off FA {b['fa']:.3%} FO {b['fo']:.1%} missed {b['missed']:.1%} F1 {b['f1']:.3f} | "
              f"max_deviation {chosen:g}: FA {v['fa']:.3%} FO {v['fo']:.1%} missed {v['missed']:.1%} "
              f"F1 {v['f1']:.3f}", flush=True)
    report["test"]["sweep"] = sweep

    # complete test frames, labelled correctly: how many right markers the rule would drop
    from mocaplabel.verify import verify_assignment

    whole = test_frames[np.isfinite(test_frames).all(axis=(1, 2))][::5]
    kept = sum(int((verify_assignment(occ.verifier, occ.solvers[0], f, np.arange(mm.n), chosen) >= 0).sum())
               for f in whole)
    report["test"]["complete_frames_markers_dropped"] = 1.0 - kept / (len(whole) * mm.n)
    print(f"complete test frames ({len(whole)}), true labelling: "
          f"{report['test']['complete_frames_markers_dropped']:.2%} of markers dropped")

    # throughput of the whole labelling with and without the rule, one core, clouds prepared
    cl = make_clouds(test_frames, occlusions=4, ghosts=2, n_frames=500, seed=9)
    fps = {}
    for key, rules in (("off", base), ("verified", verified)):
        t = time.perf_counter()
        label_frames(occ, rules, cl)
        fps[key] = round(cl.n_frames / (time.perf_counter() - t))
    report["test"]["label_frames_frames_per_second"] = fps
    report["load_average_end"] = os.getloadavg()
    print(f"label_frames frames/s {fps}; load {report['load_average']} -> {report['load_average_end']}")
    (OUT / "bench_verify.json").write_text(json.dumps(report, indent=1))
    args.plot.parent.mkdir(parents=True, exist_ok=True)
    plot(report, args.plot)
    print(f"done in {time.time() - t0:.0f} s; {OUT / 'bench_verify.json'}, {args.plot}")


if __name__ == "__main__":
    np.seterr(all="ignore")
    main()
