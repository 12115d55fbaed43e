"""`mocaplabel capturability` on a real model and a held-out walkNorm trial: table, JSON and PNG."""

from __future__ import annotations

import json
from pathlib import Path

from click.testing import CliRunner

from apps.cli import main
from tests.conftest import HELD_OUT_TRIALS, data_path


def test_capturability_report_of_a_full_solver_model(small_model_path: Path, tmp_path: Path) -> None:
    js, png = tmp_path / "cap.json", tmp_path / "cap.png"
    trial = str(data_path("gait-walknorm", HELD_OUT_TRIALS[1]))
    res = CliRunner().invoke(main, ["capturability", str(small_model_path), trial, "--occlusions", "0..2",
                                    "--frames", "150", "--step", "2", "-o", str(js), "--plot", str(png)])
    assert res.exit_code == 0, res.output
    assert "| LASI |" in res.output and "0 occl." in res.output
    rep = json.loads(js.read_text())
    assert rep["occlusions"] == [0, 1, 2] and len(rep["rows"]) == 3 and len(rep["supports"]) == 15
    clean = rep["rows"][0]["markers"]
    # without occlusion the full solver labels a held-out subject's markers, right nearly always
    assert sum(m["best_hit_rate"] is not None and m["best_hit_rate"] > 0.95 for m in clean) >= 13
    assert all(0 <= m["coverage"] <= 1 and m["present"] > 0 for m in clean)
    assert {m["best_source"] for m in clean} <= {"solver 0", "labeller"}
    # with 2 markers hidden a full solver cannot answer: no hit rate can be claimed, nothing is supported
    assert all(m["best_hit_rate"] is None and m["coverage"] == 0 for m in rep["rows"][2]["markers"])
    assert max(rep["supports"]) <= 1
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_capturability_refuses_bad_arguments(small_model_path: Path, tmp_path: Path) -> None:
    trial = str(data_path("gait-walknorm", HELD_OUT_TRIALS[1]))
    res = CliRunner().invoke(main, ["capturability", str(small_model_path), trial, "--occlusions", "a..b"])
    assert res.exit_code == 2 and "--occlusions" in res.output
    res = CliRunner().invoke(main, ["capturability", str(small_model_path), str(tmp_path / "none.c3d")])
    assert res.exit_code == 2 and "no such file" in res.output
    for option, value in (("--step", "0"), ("--frames", "-3"), ("--ghosts", "-1"), ("--target", "2")):
        res = CliRunner().invoke(main, ["capturability", str(small_model_path), trial, option, value])
        assert res.exit_code == 2 and option in res.output and "Traceback" not in res.output, option
