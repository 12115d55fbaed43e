"""One real API stack (PostgreSQL, Redis, a worker, uvicorn) for every web-app test, and the session of
three real walkNorm captures the browser test drops."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

from tests.conftest import data_path
from tests.support.api_stack import ApiStack, unlabelled_capture

SESSION = ("walkNorm_NP1001a16.c3d", "walkNorm_NP1002a07.c3d", "walkNorm_NP1003a09.c3d")
SUBJECTS = ("NP1001a", "NP1002a", "NP1003a")
N_FRAMES = 240


@pytest.fixture(scope="package")
def stack(tmp_path_factory):
    if shutil.which("redis-cli") is None:
        pytest.skip("redis not installed")
    # a corrected C3D is held to the upload limits; test_webapp_api sends one of ~950 channels (more bytes
    # than any JSON body may be), so this stack admits 1024 points per frame (the default is 512)
    s = ApiStack(tmp_path_factory.mktemp("webapp"), worker_concurrency=2,
                 extra_env={"MOCAPLABEL_MAX_POINTS_PER_FRAME": "1024"})
    try:
        yield s
    finally:
        s.close()


@pytest.fixture(scope="package")
def session_files(tmp_path_factory) -> list[Path]:
    """What a clinic exports after a session: anonymous captures of three subjects' walks."""
    folder = tmp_path_factory.mktemp("session")
    return [unlabelled_capture(data_path("gait-walknorm", name), folder / name, n_frames=N_FRAMES, seed=i)
            for i, name in enumerate(SESSION)]
