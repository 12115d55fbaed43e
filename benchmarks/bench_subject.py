"""Subject adaptation (``mocaplabel.subject``) of the occlusion search, subject-held-out walkNorm, per trial.

A clinic uploads a trial, so the protocol here is per trial: every frame of each trial is corrupted once
(k random markers hidden, g ghosts, half near 40-200 mm from a marker / half uniform in the body's box,
candidates shuffled; seed ``seed * 1000 + trial index``) and the trial's clouds are labelled together,
as ``mocaplabel label --adapt-subject`` does. Rates are pooled over the trials' frames.

Split as ``bench_occluded.py`` / ``bench_verify.py``: sorted subject ids, the first 12 train, the last 6
(NP1014 NP1022 NP1023 NP1025 NP1026 NP1027, 9 trials) are only ever labelled.
1. validation: the validation occlusion model of ``bench_verify.py`` (8 subjects), its verifier and
   subject prior fitted on those 8, the trials of NP1010-NP1013 labelled at 4 + 2;
   ``subject_max_deviation`` = the threshold with the lowest validation FO among those whose validation
   FA is at most half the bar (0.025 %): half, because FA moved from validation to test by 1.4x for the
   cross-subject threshold;
2. test: ``artifacts/occluded/occlusion.model`` with a verifier and subject prior fitted on its 12
   training subjects (written to ``artifacts/subject/occlusion_adapted.model``, with verify_markers on
   for single frames), every threshold once at
   4 + 2 (the FA-vs-FO curve, next to the cross-subject verifier's on the same clouds), then the sweep
   k = 1..5 with 2 and with 0 ghosts at the chosen one, the profile from fewer frames, and frame-order
   invariance.

    python benchmarks/bench_occluded.py --frames 1000   # once: the occlusion model
    python benchmarks/bench_verify.py                   # once: the validation model
    python benchmarks/bench_subject.py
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
OUT = ROOT / "artifacts" / "subject"
ADAPTED = (-3.0, -2.0, -1.0, 0.0, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 8.0, 12.0)
CROSS = (-7.0, -6.0, -5.5, -5.0, -4.5, -4.0, -3.0, -2.0)
FA_TARGET = 0.00025


def trial_passes(model, trials, mm, k: int, g: int, seed: int, profile_frames: int | None = None):
    """Per trial: (clouds, ``SubjectPasses``), what ``label_subject`` thresholds, so every threshold is
    measured from one labelling. ``profile_frames``: the profile from that many random frames only."""
    from mocaplabel.evaluation import trial_clouds
    from mocaplabel.labelling import NODE_BUDGET
    from mocaplabel.labelling.subject import subject_passes

    out = []
    for i, trial in enumerate(trials):
        cl = trial_clouds(trial, mm, i, occlusions=k, ghosts=g, seed=seed)
        allowed = None
        if profile_frames is not None:
            allowed = np.zeros(cl.n_frames, dtype=bool)
            pick = np.random.default_rng([seed, i, profile_frames]).permutation(cl.n_frames)[:profile_frames]
            allowed[pick] = True
        out.append((cl, subject_passes(model, cl.points, cl.offsets, model.rules, NODE_BUDGET,
                                       profile_from=allowed)))
    return out


def curve(parts, which: str, thresholds, max_deviation: float = -4.5, min_share: float = 0.5,
          model=None) -> list[dict]:
    """FA/FO per threshold: ``which`` "cross" (per frame with the cross-subject verifier, through the
    Labeller's ``label_frames`` with ``verify_markers``, so with its choice between labellings; needs
    ``model``) or "adapted" (subject adaptation; ``max_deviation`` for the markers with less than
    ``min_share`` profiled)."""
    from mocaplabel.evaluation import score
    from mocaplabel.labelling import Labeller, LabellingOptions

    truth = np.concatenate([p[0].truth for p in parts])
    rows = []
    for thr in (None, *thresholds):
        if thr is None:
            v = np.concatenate([p[1].raw for p in parts])
        elif which == "cross":
            rules = dataclasses.replace(model.rules, verify_markers=True, max_deviation=thr)
            labeller = Labeller(model, LabellingOptions.with_rules(rules, adapt_subject=False))
            v = np.concatenate([labeller.label_frames(p[0].points, p[0].offsets)[0] for p in parts])
        else:
            v = np.concatenate([p[1].assignment(max_deviation, thr, min_share) for p in parts])
        r = score(v, truth)
        rows.append({"threshold": thr, **r["rates"], "wrong": r["total"]["wrong"],
                     "assigned": r["total"]["assigned"]})
    return rows


def show(title: str, rows: list[dict]) -> None:
    print(f"\n{title}\n| threshold | FA | FO | missed | F1 | wrong / assigned |\n|---|---|---|---|---|---|")
    for r in rows:
        name = "off" if r["threshold"] is None else f"{r['threshold']:g}"
        print(f"| {name} | {r['fa']:.3%} | {r['fo']:.1%} | {r['missed']:.1%} | {r['f1']:.3f} | "
              f"{r['wrong']} / {r['assigned']} |", flush=True)


def at(rows: list[dict], thr: float) -> dict:
    return next(r for r in rows if r["threshold"] == thr)


def plot(report: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.5, 4.8), dpi=120)
    for key, style in (("validation", ":"), ("test", "-")):
        for name, marker in (("cross", "o"), ("adapted", "s")):
            rows = report[key][name][1:]
            label = ("cross-subject verifier (per frame)" if name == "cross"
                     else "adapted to the trial's subject")
            ax.plot([100 * r["fa"] for r in rows], [100 * r["fo"] for r in rows], marker + style, ms=4,
                    label=f"{key}: {label}")
    chosen = at(report["test"]["adapted"], report["chosen"])
    ax.plot([100 * chosen["fa"]], [100 * chosen["fo"]], "*", ms=14, color="k",
            label=f"test, subject_max_deviation {report['chosen']:g} (chosen on validation)")
    ax.axvline(0.05, color="grey", lw=0.8)
    ax.axhline(25, color="grey", lw=0.8)
    ax.set_xscale("symlog", linthresh=0.01)
    ax.set_xlim(left=0)
    ax.set_xlabel("false assignments (%)")
    ax.set_ylabel("false occlusions (%)")
    ax.set_title("held-out walkNorm trials, 4 hidden + 2 ghosts per frame; grey: the issue's bar", fontsize=8)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=6)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--plot", type=Path, default=ROOT / "benchmarks" / "results" / "fafo_subject.png")
    ap.add_argument("--quick", action="store_true", help="validation and the 4 + 2 test cell only")
    args = ap.parse_args()

    sys.path.insert(0, str(ROOT / "benchmarks"))
    from bench_ensemble import load

    from mocaplabel import model_io
    from mocaplabel.dataset import labelled_frames, subject_id
    from mocaplabel.evaluation import score, trial_clouds
    from mocaplabel.labelling import Labeller, LabellingOptions
    from mocaplabel.markers import load_marker_model
    from mocaplabel.subject import fit_profile, fit_subject_prior
    from mocaplabel.verify import fit_verifier

    OUT.mkdir(parents=True, exist_ok=True)
    t0 = time.time()
    mm = load_marker_model("helen-hayes-15")
    train_trials, test_trials, train_s, test_s = load(4)
    fit_s, val_s = train_s[:8], train_s[8:]
    fit_trials = [t for t in train_trials if subject_id(t) in fit_s]
    val_trials = [t for t in train_trials if subject_id(t) in val_s]
    report: dict = {"fit_subjects": fit_s, "validation_subjects": val_s, "test_subjects": test_s,
                    "seed": args.seed, "load_average": os.getloadavg()}

    def equip(model, trials):
        frames, groups = labelled_frames(trials, mm, 2)
        model.verifier = fit_verifier(model.solvers[0], frames, groups)
        model.subject_prior = fit_subject_prior(model.solvers[0], frames, groups)
        return model

    # 1. validation
    val = equip(model_io.load(ROOT / "artifacts" / "verify" / "val_occlusion.model"), fit_trials)
    parts = trial_passes(val, val_trials, mm, 4, 2, args.seed)
    report["validation"] = {"frames": sum(p[0].n_frames for p in parts), "trials": len(parts),
                            "cross": curve(parts, "cross", CROSS, model=val),
                            "adapted": curve(parts, "adapted", ADAPTED)}
    show(f"validation {val_s}: cross-subject verifier, 4 + 2", report["validation"]["cross"])
    show(f"validation {val_s}: adapted to the subject, 4 + 2", report["validation"]["adapted"])
    ok = [r for r in report["validation"]["adapted"][1:] if r["fa"] <= FA_TARGET]
    if not ok:
        raise SystemExit("no threshold reaches the validation FA target")
    chosen = min(ok, key=lambda r: (r["fo"], -r["threshold"]))["threshold"]
    report["chosen"] = chosen
    print(f"chosen on validation: subject_max_deviation {chosen:g}  ({time.time() - t0:.0f} s)")

    # 2. test
    occ = equip(model_io.load(ROOT / "artifacts" / "occluded" / "occlusion.model"), train_trials)
    # single frames (gRPC) get the cross-subject verification, trials the adaptation
    rules = dataclasses.replace(occ.rules, adapt_subject=True, subject_max_deviation=chosen,
                                verify_markers=True)
    occ.rules = rules
    occ.meta["labelling_rules"] = rules.to_dict()
    occ.meta["subject_prior"] = {"subjects": train_s, "frames_step": 2,
                                 "subject_max_deviation_chosen_on": val_s}
    model_io.save(occ, OUT / "occlusion_adapted.model")
    t = time.perf_counter()
    parts = trial_passes(occ, test_trials, mm, 4, 2, args.seed)
    n_test = sum(p[0].n_frames for p in parts)
    report["test"] = {"frames": n_test, "trials": len(parts),
                      "cross": curve(parts, "cross", CROSS, model=occ),
                      "adapted": curve(parts, "adapted", ADAPTED)}
    show(f"test {test_s}: cross-subject verifier, 4 + 2", report["test"]["cross"])
    show(f"test {test_s}: adapted to the subject, 4 + 2", report["test"]["adapted"])

    # Labeller.label_sequence (what label/REST/workers run) gives what the threshold applied here gives
    adapting = Labeller(occ, LabellingOptions.with_rules(rules, adapt_subject=True))
    t = time.perf_counter()
    a = [adapting.label_sequence(p[0].points, p[0].offsets)[0] for p in parts]
    report["label_subject_frames_per_s"] = round(n_test / (time.perf_counter() - t))
    r = score(np.concatenate(a), np.concatenate([p[0].truth for p in parts]))
    row = at(report["test"]["adapted"], chosen)
    assert (r["total"]["wrong"], r["total"]["assigned"]) == (row["wrong"], row["assigned"]), (r, row)
    print(f"label_subject agrees; {report['label_subject_frames_per_s']} frames/s")

    # frame order carries nothing: the profile of a shuffled trial is the same
    cl, raw = parts[0][0], parts[0][1].raw
    perm = np.random.default_rng(7).permutation(cl.n_frames)
    pts = np.concatenate([cl.frame(f) for f in perm])
    offs = np.concatenate([[0], np.cumsum([cl.offsets[f + 1] - cl.offsets[f] for f in perm])])
    same = np.array_equal(fit_profile(occ.subject_prior, occ.solvers[0], cl.points, cl.offsets, raw).mean,
                          fit_profile(occ.subject_prior, occ.solvers[0], pts, offs, raw[perm]).mean)
    report["order_invariant_profile"] = bool(same)
    print(f"profile of a shuffled trial identical: {same}")
    plot(report, args.plot)

    if not args.quick:
        sweep = []
        for g in (2, 0):
            for k in (1, 2, 3, 4, 5):
                parts = trial_passes(occ, test_trials, mm, k, g, args.seed)
                cross = curve(parts, "cross", (occ.rules.max_deviation,), model=occ)
                adapted = curve(parts, "adapted", (chosen,))
                cell = {"occlusions": k, "ghosts": g, "off": cross[0], "cross": cross[1],
                        "adapted": adapted[1]}
                sweep.append(cell)
                off, cr, ad = cell["off"], cell["cross"], cell["adapted"]
                print(f"k={k} g={g}: off FA {off['fa']:.3%} FO {off['fo']:.1%} | cross "
                      f"{occ.rules.max_deviation:g}: FA {cr['fa']:.3%} FO {cr['fo']:.1%} | adapted "
                      f"{chosen:g}: FA {ad['fa']:.3%} FO {ad['fo']:.1%} ({ad['wrong']} / {ad['assigned']})",
                      flush=True)
        report["sweep"] = sweep
        few = []
        for n in (20, 50, 100, 200):
            parts = trial_passes(occ, test_trials, mm, 4, 2, args.seed, profile_frames=n)
            row = at(curve(parts, "adapted", (chosen,)), chosen)
            few.append({"profile_frames": n, **row})
            print(f"profile from {n} frames per trial: FA {row['fa']:.3%} FO {row['fo']:.1%}", flush=True)
        report["profile_frames"] = few
        # how many frames of a trial a profile needs, as a user sees it: a short trial, labelled whole
        short = []
        for n in (20, 50, 100):
            rows = []
            for i, trial in enumerate(test_trials):
                cl = trial_clouds(trial, mm, i, occlusions=4, ghosts=2, seed=args.seed, first=n)
                a, _, _ = adapting.label_sequence(cl.points, cl.offsets)
                rows.append((a, cl.truth))
            r = score(np.concatenate([x[0] for x in rows]), np.concatenate([x[1] for x in rows]))["rates"]
            short.append({"trial_frames": n, **r})
            print(f"trials cut to their first {n} frames: FA {r['fa']:.3%} FO {r['fo']:.1%}", flush=True)
        report["short_trials"] = short
        # a real-time stream (gRPC StreamLabels with adapt_subject): frames in time order, each checked
        # against the person profiled from the earlier ones only
        got, truth, first, t = [], [], [], time.perf_counter()
        for i, trial in enumerate(test_trials):
            cl = trial_clouds(trial, mm, i, occlusions=4, ghosts=2, seed=args.seed)
            stream = adapting.stream()
            out = [stream.label(cl.frame(f)) for f in range(cl.n_frames)]
            got.append(np.array([o[0].assignment for o in out]))
            truth.append(cl.truth)
            first.append(int(np.argmax([o[1] for o in out])))
        r = score(np.concatenate(got), np.concatenate(truth))["rates"]
        report["stream"] = {**r, "frames_per_s": round(n_test / (time.perf_counter() - t)),
                            "first_adapted_frame": first}
        print(f"stream (causal profile): FA {r['fa']:.3%} FO {r['fo']:.1%}; first adapted frame {first}; "
              f"{report['stream']['frames_per_s']} frames/s", flush=True)
    report["seconds"] = round(time.time() - t0)
    (OUT / "bench_subject.json").write_text(json.dumps(report, indent=1))
    print(f"done in {report['seconds']} s; {OUT / 'bench_subject.json'}, {args.plot}")


if __name__ == "__main__":
    main()
