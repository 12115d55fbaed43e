"""``mocaplabel triangulate``: 2D blobs + calibration -> unlabelled candidate C3D.

``mocaplabel simulate-rig``: a simulated camera rig over a real 3D trial (calibration + 2D frames), to
try the 2D path end to end.
"""

from __future__ import annotations

import json
from pathlib import Path

import click
import numpy as np

from mocaplabel.cameras import (
    CaptureNoise,
    ReconstructionSettings,
    read_calibration,
    read_frames2d,
    reconstruct,
    rig_for_trial,
    simulate_capture,
    write_calibration,
    write_frames2d,
)
from mocaplabel.errors import TrialFormatError

from . import main


def write_candidates_c3d(path: Path, points: np.ndarray, residual: np.ndarray, rate: float,
                         prefix: str = "C") -> None:
    """(T, m, 3) mm candidates (NaN padding) and (T, m) residual px (-1 padding) as an unlabelled C3D:
    channels ``C001`` ...; the C3D residual of each sample is the candidate's RMS reprojection error in px
    (0.01 px resolution), -1 where the channel is empty in that frame."""
    import ezc3d

    T, m, _ = points.shape
    c3d = ezc3d.c3d()
    c3d["parameters"]["POINT"]["RATE"]["value"] = [float(rate)]
    c3d["parameters"]["POINT"]["LABELS"]["value"] = [f"{prefix}{i + 1:03d}" for i in range(m)]
    c3d["parameters"]["POINT"]["UNITS"]["value"] = ["mm"]
    # Float storage keeps the residual in a 16-bit integer times |SCALE|: -0.01 gives 0.01 px steps.
    c3d["parameters"]["POINT"]["SCALE"]["value"] = [-0.01]
    data = np.zeros((4, m, T))
    data[:3] = np.nan_to_num(points.transpose(2, 1, 0), nan=0.0)
    data[3] = 1.0
    c3d["data"]["points"] = data
    c3d["data"]["meta_points"]["residuals"] = residual.T[None].astype(np.float64)
    c3d["data"]["meta_points"]["camera_masks"] = np.zeros((7, m, T), dtype=bool)
    c3d.write(str(path))


@main.command("triangulate")
@click.option("--calibration", "calibration_path", required=True, type=click.Path(path_type=Path),
              help="Calibration: .json, .yaml/.yml/.xml (OpenCV) or .toml (anipose).")
@click.argument("frames2d", type=click.Path(path_type=Path))
@click.option("-o", "--output", required=True, type=click.Path(path_type=Path), help="Candidate cloud .c3d")
@click.option("--max-residual", default=ReconstructionSettings.max_residual_px, show_default=True,
              help="Keep points whose RMS reprojection error (px) is below this.")
@click.option("--pixel-sensitivity", default=ReconstructionSettings.pixel_sensitivity, show_default=True,
              help="2D measurement sensitivity (px), the OAT step of the merge tolerance.")
@click.option("--min-cameras", default=ReconstructionSettings.min_cameras, show_default=True)
def triangulate_cmd(calibration_path: Path, frames2d: Path, output: Path, max_residual: float,
                    pixel_sensitivity: float, min_cameras: int) -> None:
    """Reconstruct candidate clouds from 2D blob frames (.json/.npz) and write an unlabelled C3D."""
    group = read_calibration(calibration_path)
    frames = read_frames2d(frames2d)
    settings = ReconstructionSettings(max_residual_px=max_residual, pixel_sensitivity=pixel_sensitivity,
                                      min_cameras=min_cameras)
    rec = reconstruct(frames, group, settings)
    pts, res = rec.padded()
    write_candidates_c3d(output, pts, res, frames.rate)
    counts = np.diff(rec.frame_starts)
    click.echo(json.dumps({
        "frames": len(rec), "candidates_per_frame": float(counts.mean()) if len(counts) else 0.0,
        "residual_median_px": float(np.median(rec.residual)) if len(rec.residual) else None,
        "sensitivity_median_mm": float(np.median(rec.sensitivity)) if len(rec.residual) else None,
        "output": str(output),
    }))


@main.command("simulate-rig")
@click.argument("trial", type=click.Path(path_type=Path))
@click.option("-o", "--out-dir", required=True, type=click.Path(path_type=Path))
@click.option("--cameras", "n_cameras", default=6, show_default=True)
@click.option("--fov", default=70.0, show_default=True, help="Horizontal field of view, degrees.")
@click.option("--noise", default=0.3, show_default=True, help="Centroid noise std, px.")
@click.option("--dropout", default=0.1, show_default=True, help="Blob dropout probability.")
@click.option("--spurious", default=2.0, show_default=True, help="Mean spurious blobs per camera and frame.")
@click.option("--seed", default=0, show_default=True)
def simulate_rig_cmd(trial: Path, out_dir: Path, n_cameras: int, fov: float, noise: float, dropout: float,
                     spurious: float, seed: int) -> None:
    """Write calibration.json and frames2d.npz of a simulated ring rig filming TRIAL's markers."""
    try:
        from mocaplabel.io import read_trial
    except ImportError:
        raise TrialFormatError("reading trials needs mocaplabel.io, which this install lacks") from None
    tr = read_trial(trial)
    group = rig_for_trial(tr.points, vertical_axis=tr.vertical_axis, n_cameras=n_cameras, fov_deg=fov,
                          seed=seed)
    frames = simulate_capture(tr.points, group, CaptureNoise(noise, dropout, 0.0, spurious), tr.rate,
                              tr.labels, seed)
    out_dir.mkdir(parents=True, exist_ok=True)
    write_calibration(group, out_dir / "calibration.json")
    write_frames2d(frames, out_dir / "frames2d.npz")
    click.echo(json.dumps({"calibration": str(out_dir / "calibration.json"),
                           "frames2d": str(out_dir / "frames2d.npz"), "frames": frames.n_frames,
                           "blobs_per_camera_frame": float(frames.counts.mean())}))
