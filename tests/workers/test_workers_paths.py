"""Job parameters name training files; they must stay inside the data folder."""

from __future__ import annotations

from pathlib import Path

import pytest

from mocaplabel.errors import MocapError
from workers.train import resolve_files


def test_files_inside_the_data_folder_resolve(tmp_path: Path) -> None:
    (tmp_path / "gait").mkdir()
    (tmp_path / "gait" / "a.c3d").write_bytes(b"x")
    assert resolve_files(["gait/a.c3d"], tmp_path) == [(tmp_path / "gait" / "a.c3d").resolve()]


@pytest.mark.parametrize("name", ["/etc/passwd", "../../etc/passwd", "gait/../../outside.c3d"])
def test_paths_outside_the_data_folder_are_refused_without_probing(tmp_path: Path, name: str) -> None:
    root = tmp_path / "data"
    root.mkdir()
    (tmp_path / "outside.c3d").write_bytes(b"x")
    with pytest.raises(MocapError, match="outside the data folder"):
        resolve_files([name], root)


def test_workers_read_the_data_folder_from_the_tests_setting(tmp_path: Path,
                                                             monkeypatch: pytest.MonkeyPatch) -> None:
    """MOCAPLABEL_DATA (what tests and benchmarks read) moves the workers' data folder too, so a clone
    outside the shared tree finds the trials; MOCAPLABEL_DATA_DIR, the settings' own name, wins."""
    from models_store.settings import Settings

    monkeypatch.delenv("MOCAPLABEL_DATA_DIR", raising=False)
    monkeypatch.setenv("MOCAPLABEL_DATA", str(tmp_path / "a"))
    assert Settings().data_dir == tmp_path / "a"
    monkeypatch.setenv("MOCAPLABEL_DATA_DIR", str(tmp_path / "b"))
    assert Settings().data_dir == tmp_path / "b"
    (tmp_path / "b" / "x.c3d").parent.mkdir()
    (tmp_path / "b" / "x.c3d").write_bytes(b"")
    assert resolve_files(["x.c3d"], Settings().data_dir) == [(tmp_path / "b" / "x.c3d").resolve()]
