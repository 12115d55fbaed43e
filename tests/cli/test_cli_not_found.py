"""The one not-found family at the command line: whatever names something missing (an input file, a
model file, a motion, a version in the store) exits with code 2 and one readable line."""

from __future__ import annotations

from pathlib import Path

from mocaplabel import errors
from models_store import NotFoundError as StoreNotFoundError
from tests.cli.test_cli_core import run
from tests.conftest import HELD_OUT_TRIALS, data_path


def _one_line_exit_2(res, needle: str) -> None:
    assert res.returncode == 2, res.stderr
    assert "Traceback" not in res.stderr
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and needle in lines[0], res.stderr


def test_a_missing_model_file(tmp_path: Path) -> None:
    src = data_path("gait-walknorm", HELD_OUT_TRIALS[0])
    res = run("label", str(src), "--model", str(tmp_path / "absent.model"), "-o", str(tmp_path / "o.c3d"))
    _one_line_exit_2(res, "cannot read model")


def test_a_missing_input_file(tmp_path: Path, small_model_path: Path) -> None:
    res = run("label", str(tmp_path / "absent.c3d"), "--model", str(small_model_path),
              "-o", str(tmp_path / "o.c3d"))
    _one_line_exit_2(res, "no such file")


def test_unknown_motion_and_version_in_the_store(tmp_path: Path) -> None:
    assert issubclass(StoreNotFoundError, errors.NotFoundError)
    store = f"sqlite:///{tmp_path / 'store.db'}"
    _one_line_exit_2(run("models", "show", "juggling", "--store", store), "juggling")
    _one_line_exit_2(run("models", "show", "gait", "99", "--store", store), "no version 99")
