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


_TRIALS: dict[str, object] = {}


def walknorm_trial(name: str):
    """The walkNorm trial ``name`` as ``mocaplabel.io.read_trial`` reads it, read once per test session:
    each read runs ezc3d in a child process (about a second on CI), and the same ten trials are the
    inputs of dozens of fixtures. Each call returns a deep copy, so a test that changes its trial changes
    no other test's. Tests of the readers themselves call ``read_trial``."""
    import copy

    if name not in _TRIALS:
        from mocaplabel.io import read_trial

        _TRIALS[name] = read_trial(data_path("gait-walknorm", name))
    return copy.deepcopy(_TRIALS[name])


def complete_frames(names: tuple[str, ...], step: int):
    """(frames (F, 15, 3), groups (F,)) of walkNorm trials ``names``, every ``step``-th frame, only those with
    all 15 Helen Hayes markers: what the occlusion tests corrupt and fit on."""
    import numpy as np

    from mocaplabel.dataset import labelled_frames
    from mocaplabel.markers import load_marker_model

    mm = load_marker_model("helen-hayes-15")
    frames, groups = labelled_frames([walknorm_trial(n) for n in names], mm, step)
    keep = np.isfinite(frames).all(axis=(1, 2))
    return frames[keep], groups[keep]


_TRAINED: dict[tuple[tuple[str, ...], str, str], bytes] = {}


def trained_model_bytes(names: tuple[str, ...], config=None, marker_model: str = "helen-hayes-15") -> bytes:
    """``model_io.dumps`` of a model trained on walkNorm trials ``names`` with ``config`` (default
    ``TrainConfig.fast()``). Trained once per test session for each (names, config, marker model): several
    modules train the same small model, and training is deterministic, so they share one. Bytes, so no
    test can change another's model; ``model_io.loads`` gives each caller its own object."""
    from mocaplabel.training import TrainConfig

    config = config or TrainConfig.fast()
    key = (tuple(names), repr(config), marker_model)  # the config holds dicts: its repr is the key
    if key not in _TRAINED:
        from mocaplabel import model_io
        from mocaplabel.markers import load_marker_model
        from mocaplabel.training import train

        trials = [walknorm_trial(name) for name in names]
        _TRAINED[key] = model_io.dumps(train(trials, load_marker_model(marker_model), config))
    return _TRAINED[key]


@pytest.fixture(scope="session")
def small_model_path(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A real full-solver model trained (fast settings, ~20 s) on eight walkNorm subjects."""
    path = tmp_path_factory.mktemp("models") / "small.model"
    path.write_bytes(trained_model_bytes(TRAIN_TRIALS))
    return path


@pytest.fixture(scope="session")
def small_model(small_model_path: Path):
    from mocaplabel import model_io

    return model_io.load(small_model_path)
