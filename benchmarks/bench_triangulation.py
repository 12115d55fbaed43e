"""Issue 4 benchmark: 2D blobs -> candidate clouds on simulated rigs filming real walkNorm trials.

    python benchmarks/bench_triangulation.py                  # accuracy + throughput, ~2 min on 2 cores
    python benchmarks/bench_triangulation.py --quick          # fewer frames, for a smoke run
    python benchmarks/bench_triangulation.py --model M.json   # also labelling FA/FO, true vs reconstructed

Accuracy: held-out walkNorm trials (subjects NP1025, NP1026, NP1027), 6-camera ring rig (800x800 px,
70 degree FOV, k1 = -0.08), 0.3 px noise, 10 % blob dropout, Poisson(2) spurious blobs per camera and
frame; a marker seen by >= 2 cameras counts as recovered when a candidate is within 10 mm (one-to-one).
Throughput: ``reconstruct`` (undistortion + composition + merging) on one core, median of 3 runs.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("NUMBA_NUM_THREADS", "1")

import cv2
import ezc3d
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from mocaplabel.cameras import (  # noqa: E402
    CaptureNoise,
    ReconstructionSettings,
    reconstruct,
    rig_for_trial,
    score_reconstruction,
    simulate_capture,
    views_per_marker,
)

DATA = Path(os.environ.get("MOCAPLABEL_DATA", ROOT.parent / "shared" / "data")) / "gait-walknorm"
HELD_OUT = ("walkNorm_NP1025a16.c3d", "walkNorm_NP1026a11.c3d", "walkNorm_NP1027a18.c3d")
PIG_LOWER = ("LASI", "RASI", "LPSI", "RPSI", "LTHI", "RTHI", "LKNE", "RKNE", "LTIB", "RTIB", "LANK", "RANK",
             "LHEE", "RHEE", "LTOE", "RTOE")
# Plug-in Gait writes virtual "bone" points (origin/anterior/lateral/proximal of each segment) into POINT.
_BONES = ("PEL", "LFE", "LTI", "LFO", "LTO", "RFE", "RTI", "RFO", "RTO", "HED", "LCL", "RCL", "TRX", "LHU",
          "LRA", "LHN", "RHU", "RRA", "RHN")


def physical_markers(path: Path) -> tuple[list[str], np.ndarray, float]:
    """Labels and (T, N, 3) mm of the physical markers (no model outputs, bones or unnamed channels)."""
    c3d = ezc3d.c3d(str(path))
    P = c3d["parameters"]["POINT"]
    labels = list(P["LABELS"]["value"]) + list(P.get("LABELS2", {}).get("value", []))
    outputs = set()
    for group in ("ANGLES", "FORCES", "MOMENTS", "POWERS", "MODELED_MARKERS"):
        outputs |= set(P.get(group, {}).get("value", []))
    keep = [i for i, lab in enumerate(labels)
            if lab not in outputs and not lab.startswith("*")
            and not (len(lab) == 4 and lab[:3] in _BONES and lab[3] in "OALP")]
    pts = c3d["data"]["points"][:3, keep].transpose(2, 1, 0).astype(np.float64)
    pts[c3d["data"]["meta_points"]["residuals"][0, keep].T < 0] = np.nan
    pts[(pts == 0).all(axis=2)] = np.nan
    return [labels[i] for i in keep], pts, float(P["RATE"]["value"][0])


def subset(labels: list[str], pts: np.ndarray, names: tuple[str, ...] | int) -> tuple[list[str], np.ndarray]:
    if isinstance(names, int):  # the first n physical markers with the most data
        order = np.argsort(-np.isfinite(pts[..., 0]).sum(axis=0), kind="stable")[:names]
        idx = sorted(order)
    else:
        idx = [labels.index(n) for n in names]
    return [labels[i] for i in idx], pts[:, idx]


def accuracy(trials, n_cameras: int, frames: slice, seed: int) -> dict:
    rows = {}
    for set_name, names in (("pig-lower-16", PIG_LOWER), ("all physical", None)):
        agg = {"seen": 0, "rec": 0, "err": [], "ghosts": [], "clean_max": 0.0, "clean_missed": 0, "blobs": []}
        for labels, pts_all, _rate in trials:
            labs, pts = (labels, pts_all) if names is None else subset(labels, pts_all, names)
            pts = pts[frames]
            group = rig_for_trial(pts, n_cameras=n_cameras, seed=seed)
            clean = simulate_capture(pts, group, CaptureNoise(0.0, 0.0, 0.0, 0.0), seed=seed)
            sc = score_reconstruction(reconstruct(clean, group), pts, views_per_marker(clean, pts.shape[1]))
            agg["clean_max"] = max(agg["clean_max"], sc["error_max_mm"])
            agg["clean_missed"] += sc["markers_seen_2plus"] - sc["recovered"]
            noisy = simulate_capture(pts, group, CaptureNoise(0.3, 0.1, 0.0, 2.0), seed=seed + 1)
            rec = reconstruct(noisy, group)
            sc = score_reconstruction(rec, pts, views_per_marker(noisy, pts.shape[1]), match_mm=10.0)
            agg["seen"] += sc["markers_seen_2plus"]
            agg["rec"] += sc["recovered"]
            agg["ghosts"].append((sc["ghosts_per_frame"], sc["frames"]))
            agg["blobs"].append(noisy.counts.mean())
            agg["err"].append(_errors(rec, pts))
        err = np.concatenate(agg["err"])
        g = np.array(agg["ghosts"])
        rows[set_name] = {
            "markers": len(labs) if names is not None else "per trial",
            "blobs_per_camera_frame": round(float(np.mean(agg["blobs"])), 1),
            "noise_free_max_error_mm": agg["clean_max"],
            "noise_free_missed": agg["clean_missed"],
            "seen_2plus": agg["seen"],
            "recovered_pct": round(100.0 * agg["rec"] / agg["seen"], 3),
            "error_median_mm": round(float(np.median(err)), 3),
            "error_p95_mm": round(float(np.percentile(err, 95)), 3),
            "ghosts_per_frame": round(float((g[:, 0] * g[:, 1]).sum() / g[:, 1].sum()), 3),
        }
    return rows


def _errors(rec, pts) -> np.ndarray:
    out = []
    for t in range(len(rec)):
        cand, truth = rec[t], pts[t]
        ok = np.isfinite(truth).all(axis=1)
        if len(cand) and ok.any():
            d = np.linalg.norm(cand[:, None] - truth[ok][None], axis=2).min(axis=0)
            out.append(d[d < 10.0])
    return np.concatenate(out) if out else np.zeros(0)


def throughput(trial, n_cameras: int, n_markers: int, frames: slice, repeats: int = 3) -> dict:
    labels, pts_all, _ = trial
    _, pts = subset(labels, pts_all, n_markers)
    pts = pts[frames]
    group = rig_for_trial(pts, n_cameras=n_cameras)
    cap = simulate_capture(pts, group, CaptureNoise(0.3, 0.1, 0.0, 2.0), seed=7)
    reconstruct(cap, group)  # compile / warm caches
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        rec = reconstruct(cap, group)
        times.append(time.perf_counter() - t0)
    dt = float(np.median(times))
    return {"cameras": n_cameras, "markers": n_markers,
            "blobs_per_camera": round(float(cap.counts.mean()), 1),
            "frames": cap.n_frames, "frames_per_s": round(cap.n_frames / dt),
            "raw_per_frame": round(float(rec.n_raw.mean()), 1),
            "candidates_per_frame": round(float(np.diff(rec.frame_starts).mean()), 1)}


def labelling(trials, model_path: Path, frames: slice, seed: int) -> dict:
    """FA / FO of the labeller on true clouds vs reconstructed clouds (needs mocaplabel.model_io)."""
    from mocaplabel.labelling import Labeller
    from mocaplabel.model_io import load

    model = load(model_path)
    labeller = Labeller(model)
    names = tuple(getattr(model, "markers", ()) or model.marker_model.markers)
    out = {"true": [0, 0, 0], "reconstructed": [0, 0, 0]}  # FA, FO, visible markers
    for labels, pts_all, _ in trials:
        allp = pts_all[frames]
        idx = [labels.index(n) for n in names]
        group = rig_for_trial(allp, n_cameras=6, seed=seed)
        cap = simulate_capture(allp, group, CaptureNoise(0.3, 0.1, 0.0, 2.0), seed=seed + 1)
        rec = reconstruct(cap, group)
        truth = allp[:, idx]
        for t in range(len(rec)):
            cloud_true = allp[t][np.isfinite(allp[t]).all(axis=1)]
            for kind, cloud in (("true", cloud_true), ("reconstructed", rec[t])):
                fl = labeller.label_frame(cloud, vertical_axis=2)
                for m in range(len(names)):
                    if not np.isfinite(truth[t, m]).all():
                        continue
                    out[kind][2] += 1
                    c = int(fl.assignment[m])
                    if c < 0:
                        out[kind][1] += 1
                    elif np.linalg.norm(cloud[c] - truth[t, m]) > 10.0:
                        out[kind][0] += 1
    return {k: {"FA_pct": 100 * v[0] / max(v[2], 1), "FO_pct": 100 * v[1] / max(v[2], 1), "markers": v[2]}
            for k, v in out.items()}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="200 frames per trial, one repeat")
    ap.add_argument("--model", type=Path, help="labelling model for FA/FO (mocaplabel.model_io.load)")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    cv2.setNumThreads(1)
    frames = slice(0, 200) if args.quick else slice(None)
    trials = [physical_markers(DATA / name) for name in HELD_OUT]
    report = {"machine": f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores (shared)",
              "trials": list(HELD_OUT), "settings": ReconstructionSettings().__dict__}
    t0 = time.perf_counter()
    report["accuracy_6cam"] = accuracy(trials, 6, frames, args.seed)
    print(json.dumps(report["accuracy_6cam"], indent=1), flush=True)
    rows = []
    for n_cam, n_mark in [(6, 18), (4, 18), (8, 18), (12, 18), (6, 8), (6, 32), (6, 48), (6, 64)]:
        rows.append(throughput(trials[0], n_cam, n_mark, frames, 1 if args.quick else 3))
        print(json.dumps(rows[-1]), flush=True)
    report["throughput"] = rows
    if args.model:
        report["labelling"] = labelling(trials, args.model, frames, args.seed)
        print(json.dumps(report["labelling"], indent=1))
    report["wall_s"] = round(time.perf_counter() - t0, 1)
    out = ROOT / "artifacts" / "bench_triangulation.json"  # git-ignored
    out.parent.mkdir(exist_ok=True)
    out.write_text(json.dumps(report, indent=1, default=str))
    print(f"wrote {out} in {report['wall_s']} s")


if __name__ == "__main__":
    main()
