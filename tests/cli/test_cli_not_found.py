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


SHIPPED = Path(__file__).resolve().parents[2] / "mocaplabel" / "data" / "gait-helen-hayes-15.model"


def test_unreadable_inputs_fail_on_one_line_before_any_progress(tmp_path: Path) -> None:
    """A file that is no C3D, one with no point channels (written by ezc3d), a force-plate and EMG file
    of the corpus with no 3D points, and one whose every sample is a gap: exit 2 and the reader's one
    line, with no progress bar printed first (the input is read before labelling starts)."""
    import ezc3d
    import numpy as np

    text = tmp_path / "notes.c3d"
    text.write_text("hello\n")
    emg = "sample_35__Mega_Electronics_Isokinetic_EMG_Angle_Torque_Sample_File.c3d"
    cases = [(text, "is neither a C3D file"), (data_path("c3d-corpus", emg), "holds no 3D point channels")]
    for name, points, needle in (("nopoints.c3d", np.zeros((4, 0, 10)), "holds no 3D point channels"),
                                 ("gaps.c3d", np.full((4, 2, 5), np.nan), "has no valid sample")):
        c = ezc3d.c3d()
        c["parameters"]["POINT"]["RATE"]["value"] = [100.0]
        c["parameters"]["POINT"]["LABELS"]["value"] = [f"M{i}" for i in range(points.shape[1])]
        c["data"]["points"] = points
        c.write(str(tmp_path / name))
        cases.append((tmp_path / name, needle))
    for src, needle in cases:
        res = run("label", str(src), "--model", str(SHIPPED), "-o", str(tmp_path / "o.c3d"))
        _one_line_exit_2(res, needle)
        assert "labelling" not in res.stderr
    assert not (tmp_path / "o.c3d").exists()
