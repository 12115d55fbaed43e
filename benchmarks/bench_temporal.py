"""`mocaplabel label --temporal` vs per-frame labelling vs the tracker baseline, held-out walkNorm subjects.

Each held-out trial becomes an anonymous capture, labelled through ``Labeller.label_trial``:

- the 15 Helen Hayes markers as channels in a shuffled order, hidden per the occlusion protocol
  (a hidden sample is a gap in its channel);
- ``--ghosts`` ghost channels, each holding one ghost for a run of 5-30 frames: half follow a real marker at
  a fixed 40-200 mm offset (a persistent wrong 2D match), half sit still in the body's box (a reflection);
- "trajectories": channels kept as they are (the auto mode finds channel continuity); "re-shuffled": the
  present points of every frame packed into channels in a random order (nearest-neighbour tracklets).

Occlusion protocols: ``iid`` hides ``--occlusions`` random markers in every frame (the chapter-5 protocol;
with it every frame misses markers); ``bursts`` hides each marker in runs (start probability per frame
``--burst-start``, mean length ``--burst-length`` frames), as a marker behind a limb is hidden for a while.
FA = wrong / assigned, FO = present-but-unassigned / unassigned (thesis), missed = present-but-unassigned
/ present. Baseline: ``benchmarks/baseline_tracker.py`` seeded with the truth at frame 0 (20 mm gate,
and widened while missing).

    python benchmarks/bench_temporal.py --model mocaplabel/data/gait-helen-hayes-15.model --json out.json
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
DATA = Path(os.environ.get("MOCAPLABEL_DATA", ROOT.parent / "shared" / "data")) / "gait-walknorm"
VARIANTS = {  # consolidate_trial options: the default (what --temporal runs) and its steps alone
    "--temporal": {},
    "--temporal without interpolation fills": {"interpolate": False},
    "--temporal without linking tracklets across gaps": {"link_gap": 0.0},
    "--temporal, tracklet fills only (no veto, no interpolation)": {"veto": False, "interpolate": False},
}
HELD_OUT = ("NP1001", "NP1005", "NP1006", "NP1009", "NP1010", "NP1013")  # the shipped model's test subjects


def hidden_mask(t_count: int, n: int, rng: np.random.Generator, protocol: str, k: int, start: float,
                length: float) -> np.ndarray:
    """(T, n) True where a marker is hidden."""
    if protocol == "iid":
        hide = np.zeros((t_count, n), dtype=bool)
        for t in range(t_count):
            hide[t, rng.choice(n, size=min(k, n), replace=False)] = True
        return hide
    hide = np.zeros((t_count, n), dtype=bool)
    for j in range(n):
        t = 0
        while t < t_count:
            if rng.random() < start:
                run = int(rng.geometric(1.0 / length))
                hide[t : t + run, j] = True
                t += run
            t += 1
    return hide


def ghost_channels(markers: np.ndarray, g: int, rng: np.random.Generator) -> np.ndarray:
    """(T, g, 3) ghost channels: runs of 5-30 frames, half following a marker at an offset, half static."""
    t_count = len(markers)
    out = np.full((t_count, g, 3), np.nan)
    lo, hi = np.nanmin(markers, axis=(0, 1)) - 100.0, np.nanmax(markers, axis=(0, 1)) + 100.0
    for c in range(g):
        t = 0
        while t < t_count:
            run = int(rng.integers(5, 31))
            seg = slice(t, min(t + run, t_count))
            if rng.random() < 0.5:
                d = rng.normal(size=3)
                d *= rng.uniform(40.0, 200.0) / np.linalg.norm(d)
                out[seg, c] = markers[seg, rng.integers(markers.shape[1])] + d
            else:
                out[seg, c] = rng.uniform(lo, hi)
            t += run
    return out


def capture(markers: np.ndarray, hide: np.ndarray, ghosts: np.ndarray, rng: np.random.Generator,
            reshuffle: bool) -> tuple[np.ndarray, np.ndarray]:
    """(points (T, C, 3), truth (T, n) channel of each marker or -1)."""
    t_count, n, _ = markers.shape
    pts = markers.copy()
    pts[hide] = np.nan
    perm = rng.permutation(n)
    chans = np.concatenate([pts[:, perm], ghosts], axis=1)
    truth = np.where(np.isfinite(pts).all(axis=2), np.argsort(perm)[None, :], -1)
    if not reshuffle:
        return chans, truth
    out = np.full_like(chans, np.nan)
    new_truth = np.full_like(truth, -1)
    for t in range(t_count):
        here = np.flatnonzero(np.isfinite(chans[t]).all(axis=1))
        order = rng.permutation(len(here))
        out[t, : len(here)] = chans[t, here[order]]
        slot = np.full(chans.shape[1], -1)
        slot[here[order]] = np.arange(len(here))
        on = truth[t] >= 0
        new_truth[t, on] = slot[truth[t, on]]
    return out, new_truth


def plot(reports: list[dict], path: Path, protocol: str = "iid") -> None:
    """FA vs FO (log-log) of every run of ``protocol``, one point per report (draw), with the issue's
    temporal bar (FA <= 0.05 %, FO <= 5 %) shaded: per frame, each consolidation step, the trackers."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(11.0, 5.0), dpi=110)
    names = list(reports[0]["protocols"][protocol]["rows"])
    floor = 1e-3  # % (an FA of 0 is drawn here)
    for k, name in enumerate(names):
        pts = [(max(100 * r["protocols"][protocol]["rows"][name]["fa"], floor),
                100 * r["protocols"][protocol]["rows"][name]["fo"]) for r in reports]
        xs, ys = zip(*pts, strict=True)
        ax.plot(xs, ys, "o^sDvP*X"[k % 8], color=plt.cm.tab20(k % 20), alpha=0.9, label=name)
    ax.fill_between([floor / 2, 0.05], 1.0, 5.0, color="green", alpha=0.12,
                    label="bar: FA <= 0.05 %, FO <= 5 %")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel(f"false assignments (%, {floor:g} = none)")
    ax.set_ylabel("false occlusions (%)")
    ax.set_title(f"held-out walkNorm, {protocol} 4 hidden + 2 ghosts, {len(reports)} draws", fontsize=9)
    ax.grid(alpha=0.3, which="both")
    ax.set_ylim(1.0, 60.0)
    ax.legend(fontsize=7, loc="center left", bbox_to_anchor=(1.01, 0.5))
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--model", type=Path, default=ROOT / "mocaplabel" / "data" / "gait-helen-hayes-15.model")
    ap.add_argument("--protocols", default="iid,bursts")
    ap.add_argument("--occlusions", type=int, default=4, help="iid: markers hidden per frame")
    ap.add_argument("--burst-start", type=float, default=0.004, help="bursts: start probability per frame")
    ap.add_argument("--burst-length", type=float, default=15.0, help="bursts: mean run length, frames")
    ap.add_argument("--ghosts", type=int, default=2)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--held-out", default=",".join(HELD_OUT), help="subjects to label (the model's unseen)")
    ap.add_argument("--rules", default="{}", help='rule changes (JSON): {"occlusion_search": true}')
    ap.add_argument("--max-frames", type=int, default=0, help="first N frames of each trial (0 = all)")
    ap.add_argument("--kinds", default="trajectories,re-shuffled")
    ap.add_argument("--sweep", action="store_true",
                    help="also the grid conflict_ratio x min_share x window of consolidate_trial (tuning; "
                    "run it on benchmarks/validation_model.py's model and subjects, not the test ones)")
    ap.add_argument("--json", type=Path)
    ap.add_argument("--plot", type=Path, help="FA vs FO PNG of the iid runs (of this run, or of --replot)")
    ap.add_argument("--replot", type=Path, nargs="*", help="only draw --plot from reports (one JSON a draw)")
    args = ap.parse_args()
    if args.replot:
        plot([json.loads(p.read_text()) for p in args.replot], args.plot)
        return
    variants = dict(VARIANTS)
    if args.sweep:
        for ratio in (1.0, 2.0, 10.0):
            for share in (0.3, 0.5, 0.7):
                for window in (0.03, 0.05, 0.075):
                    variants[f"sweep ratio {ratio} share {share} window {window}"] = {
                        "conflict_ratio": ratio, "min_share": share, "window": window}

    sys.path.insert(0, str(ROOT / "benchmarks"))
    from baseline_tracker import track

    from mocaplabel import model_io
    from mocaplabel.evaluation import score
    from mocaplabel.io import read_trial
    from mocaplabel.labelling import Labeller, LabellingOptions
    from mocaplabel.labelling.consolidate import consolidate_trial
    from mocaplabel.trial import Trial

    model = model_io.load(args.model)
    model = dataclasses.replace(model, rules=dataclasses.replace(model.rules, **json.loads(args.rules)))
    labeller = Labeller(model, LabellingOptions(adapt_subject=False))
    held = args.held_out.split(",")
    files = sorted(p for p in DATA.glob("*.c3d") if any(s in p.name for s in held))
    kinds = args.kinds.split(",")
    report: dict = {"model": str(args.model), "rules": model.rules.to_dict(),
                    "files": [p.name for p in files], "ghosts": args.ghosts, "seed": args.seed,
                    "max_frames": args.max_frames, "protocols": {}}
    for protocol in args.protocols.split(","):
        rng = np.random.default_rng([args.seed, len(protocol)])
        acc: dict[str, list] = {}
        truths: dict[str, list] = {"trajectories": [], "re-shuffled": []}
        hidden_share, started = [], time.perf_counter()
        for path in files:
            src = read_trial(path)
            markers, vertical = model.marker_model.extract(src)  # model order, up-positive file axes
            if args.max_frames:
                markers = markers[: args.max_frames]
            hide = hidden_mask(len(markers), model.marker_model.n, rng, protocol, args.occlusions,
                               args.burst_start, args.burst_length)
            hidden_share.append(hide.mean())
            ghosts = ghost_channels(markers, args.ghosts, rng)
            for kind in ("trajectories", "re-shuffled"):
                pts, truth = capture(markers, hide, ghosts, rng, kind == "re-shuffled")
                if kind not in kinds:
                    continue
                trial = Trial(tuple(f"*{k}" for k in range(pts.shape[1])), pts, src.rate, "mm", vertical)
                per = labeller.label_trial(trial)
                acc.setdefault(f"{kind}: per frame", []).append(per.assignment)
                for name, opts in variants.items():
                    cons = consolidate_trial(trial, per, model=model, **opts)  # as temporal=True does
                    acc.setdefault(f"{kind}: {name} ({cons.tracklets})", []).append(cons.assignment)
                truths[kind].append(truth)
                if kind == kinds[-1]:  # the tracker sees what a user's tracker would: a cloud per frame
                    here = [np.flatnonzero(np.isfinite(pts[t]).all(axis=1)) for t in range(len(pts))]
                    offsets = np.concatenate([[0], np.cumsum([len(h) for h in here])])
                    flat = np.concatenate([pts[t, h] for t, h in enumerate(here)])
                    start = markers[0]
                    for gate_name, widen in (("tracker, 20 mm gate", False), ("tracker, widened", True)):
                        if not np.isfinite(start).all():
                            continue
                        got = track(flat, offsets, start, 20.0, widen)  # indices into each frame's cloud
                        chan = np.full_like(got, -1)
                        for t, h in enumerate(here):
                            on = got[t] >= 0
                            chan[t, on] = h[got[t, on]]
                        acc.setdefault(gate_name, []).append(chan)
                        truths.setdefault(gate_name, []).append(truth)
        rows = {}
        for name, parts in acc.items():
            truth_key = name if name.startswith("tracker") else name.split(":")[0]
            rates = score(np.concatenate(parts), np.concatenate(truths[truth_key]))["rates"]
            rows[name] = {k: round(v, 6) for k, v in rates.items()}
        report["protocols"][protocol] = {
            "frames": int(sum(len(t) for t in truths[kinds[0]])),
            "hidden_share": round(float(np.mean(hidden_share)), 4),
            "seconds": round(time.perf_counter() - started, 1),
            "rows": rows,
        }
        print(f"\n{protocol}: {report['protocols'][protocol]['frames']} frames, "
              f"{100 * report['protocols'][protocol]['hidden_share']:.1f}% of marker samples hidden")
        print("| run | FA | FO | missed | F1 |\n|---|---|---|---|---|")
        for name, r in rows.items():
            print(f"| {name} | {100 * r['fa']:.3f} % | {100 * r['fo']:.2f} % | {100 * r['missed']:.2f} % | "
                  f"{r['f1']:.3f} |")
    if args.json:
        args.json.write_text(json.dumps(report, indent=1))
    if args.plot and "iid" in report["protocols"]:
        plot([report], args.plot)


if __name__ == "__main__":
    main()
