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
