"""Shared fixtures: the real data folder, found through MOCAPLABEL_DATA (default ../shared/data)."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DATA = Path(os.environ.get("MOCAPLABEL_DATA", ROOT.parent / "shared" / "data"))


def data_path(*parts: str) -> Path:
    """A file under the data folder; skip (or fail under CI=true) when it is absent."""
    path = DATA.joinpath(*parts)
    if not path.exists():
        msg = f"real data not found at {path} (set MOCAPLABEL_DATA to the shared data folder)"
        if os.environ.get("CI", "").lower() == "true":
            pytest.fail(msg)
        pytest.skip(msg)
    return path


@pytest.fixture(scope="session")
def data_dir() -> Path:
    return data_path()


# Eight training subjects and two held-out ones, by subject id (never by frame).
TRAIN_TRIALS = (
    "walkNorm_NP1001a16.c3d", "walkNorm_NP1002a07.c3d", "walkNorm_NP1003a09.c3d", "walkNorm_NP1004a05.c3d",
    "walkNorm_NP1005a05.c3d", "walkNorm_NP1006a12.c3d", "walkNorm_NP1008a11.c3d", "walkNorm_NP1009a20.c3d",
)
HELD_OUT_TRIALS = ("walkNorm_NP1022a05.c3d", "walkNorm_NP1026a11.c3d")


def complete_frames(names: tuple[str, ...], step: int):
    """(frames (F, 15, 3), groups (F,)) of walkNorm trials ``names``, every ``step``-th frame, only those with
    all 15 Helen Hayes markers: what the occlusion tests corrupt and fit on."""
    import numpy as np

    from mocaplabel.dataset import labelled_frames
    from mocaplabel.io import read_trial
    from mocaplabel.markers import load_marker_model

    mm = load_marker_model("helen-hayes-15")
    frames, groups = labelled_frames([read_trial(data_path("gait-walknorm", n)) for n in names], mm, step)
    keep = np.isfinite(frames).all(axis=(1, 2))
    return frames[keep], groups[keep]


@pytest.fixture(scope="session")
def small_model_path(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A real full-solver model trained (fast settings, ~20 s) on eight walkNorm subjects."""
    from mocaplabel import model_io
    from mocaplabel.io import read_trial
    from mocaplabel.markers import load_marker_model
    from mocaplabel.training import TrainConfig, train

    trials = [read_trial(data_path("gait-walknorm", name)) for name in TRAIN_TRIALS]
    model = train(trials, load_marker_model("helen-hayes-15"), TrainConfig.fast())
    path = tmp_path_factory.mktemp("models") / "small.model"
    model_io.save(model, path)
    return path


@pytest.fixture(scope="session")
def small_model(small_model_path: Path):
    from mocaplabel import model_io

    return model_io.load(small_model_path)
