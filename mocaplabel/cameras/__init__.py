"""Raw 2D camera input (thesis chapter 3): calibration, massive composition, clustering and merging.

Public surface::

    Camera, CameraGroup                      frozen calibrated cameras (world -> camera, mm, px)
    read_calibration, write_calibration      JSON / OpenCV FileStorage YAML / anipose calibration.toml
    group_to_dict, group_from_dict           the JSON document (REST payload)
    Frames2D, read_frames2d, write_frames2d  anonymous blob centroids per frame and camera (JSON / NPZ)
    frames2d_to_dict, frames2d_from_dict
    reconstruct, ReconstructionSettings,     2D blobs + calibration -> candidate clouds per frame
    Reconstruction
    sensitivity, pair_sensitivity            §3.3 one-factor-at-a-time sensitivity (mm)
    ring_rig, rig_for_trial, CaptureNoise,   camera-rig simulator and its scoring
    simulate_capture, views_per_marker, score_reconstruction
"""

from ._calibration_io import group_from_dict, group_to_dict, read_calibration, write_calibration
from ._camera import Camera, CameraGroup
from ._frames2d import Frames2D, frames2d_from_dict, frames2d_to_dict, read_frames2d, write_frames2d
from ._reconstruct import Reconstruction, ReconstructionSettings, reconstruct
from ._sensitivity import pair_sensitivity, sensitivity
from ._simulator import (
    CaptureNoise,
    rig_for_trial,
    ring_rig,
    score_reconstruction,
    simulate_capture,
    views_per_marker,
)

__all__ = [
    "Camera",
    "CameraGroup",
    "CaptureNoise",
    "Frames2D",
    "Reconstruction",
    "ReconstructionSettings",
    "frames2d_from_dict",
    "frames2d_to_dict",
    "group_from_dict",
    "group_to_dict",
    "pair_sensitivity",
    "read_calibration",
    "read_frames2d",
    "reconstruct",
    "rig_for_trial",
    "ring_rig",
    "score_reconstruction",
    "sensitivity",
    "simulate_capture",
    "views_per_marker",
    "write_calibration",
    "write_frames2d",
]
