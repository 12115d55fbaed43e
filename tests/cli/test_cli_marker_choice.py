"""`mocaplabel label --motion gait` with no --markers and no --version, on a fresh store with the shipped
models: the store's one rule (ModelRegistry.for_capture, the one REST uploads get) picks the marker model,
and the summary line, --json and summary.csv say which and why."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import pytest

from mocaplabel.markers.auto import physical_markers
from tests.cli.test_cli_core import run
from tests.conftest import HELD_OUT_TRIALS, data_path, walknorm_trial
from tests.support.api_stack import unlabelled_capture
from tests.support.trials import anonymous_walknorm

CHOSEN = "frames hold 78 points, more than helen-hayes-15 knows (15 markers): labelled with plug-in-gait-39"


@pytest.fixture(scope="module")
def store(tmp_path_factory: pytest.TempPathFactory) -> str:
    """A fresh SQLite store: opened once, it installs the shipped gait models (production helen-hayes-15)."""
    from models_store import open_store

    url = f"sqlite:///{tmp_path_factory.mktemp('choice-store') / 'store.db'}"
    s = open_store(url)
    assert s.models.resolve("gait", "production").marker_model == "helen-hayes-15"
    assert {"plug-in-gait-39", "helen-hayes-15"} <= set(s.models.marker_model_versions("gait"))
    return url


@pytest.fixture(scope="module")
def captures(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """A whole walkNorm capture (its 78 physical markers, anonymous) and a Helen Hayes one (15 points)."""
    folder = tmp_path_factory.mktemp("choice-captures")
    name = HELD_OUT_TRIALS[0]
    full = anonymous_walknorm(folder, physical_markers(walknorm_trial(name)), name)
    hh = unlabelled_capture(data_path("gait-walknorm", HELD_OUT_TRIALS[1]), folder / "hh.c3d", n_frames=100)
    return {"full": full, "hh": hh}


def _why(stdout: str) -> str:
    (line,) = [s.strip() for s in stdout.splitlines() if s.strip().startswith("marker model ")]
    return line


def test_a_full_capture_goes_to_the_full_body_model_and_says_why(store, captures, tmp_path) -> None:
    out, js = tmp_path / "full.c3d", tmp_path / "full.json"
    res = run("label", str(captures["full"]), "--motion", "gait", "--store", store, "-o", str(out),
              "--json", str(js))
    assert res.returncode == 0, res.stderr
    assert _why(res.stdout).startswith(f"marker model plug-in-gait-39: {CHOSEN}"), res.stdout
    doc = json.loads(js.read_text())
    assert doc["marker_model"] == "plug-in-gait-39" and doc["marker_model_choice"].startswith(CHOSEN)
    assert doc["marker_model_why"] == doc["marker_model_choice"]
    assert len(doc["markers"]) == 34  # walkNorm carries 34 of its 39 (no UPA, FRM, RBAK)
    assert sum(doc["coverage"].values()) > 0  # it did label the capture


def test_a_fifteen_marker_cloud_stays_with_production(store, captures, tmp_path) -> None:
    js = tmp_path / "hh.json"
    res = run("label", str(captures["hh"]), "--motion", "gait", "--store", store, "-o",
              str(tmp_path / "hh.c3d"), "--json", str(js))
    assert res.returncode == 0, res.stderr
    assert _why(res.stdout) == "marker model helen-hayes-15: the production model of gait (version 1)"
    doc = json.loads(js.read_text())
    assert doc["marker_model"] == "helen-hayes-15" and "marker_model_choice" not in doc
    assert len(doc["markers"]) == 15


def test_markers_overrides_the_choice(store, captures, tmp_path) -> None:
    js = tmp_path / "asked.json"
    res = run("label", str(captures["full"]), "--motion", "gait", "--markers", "helen-hayes-15", "--store",
              store, "-o", str(tmp_path / "asked.c3d"), "--json", str(js))
    assert res.returncode == 0, res.stderr
    assert _why(res.stdout) == "marker model helen-hayes-15: asked for with --markers helen-hayes-15"
    doc = json.loads(js.read_text())
    assert doc["marker_model"] == "helen-hayes-15" and "marker_model_choice" not in doc


def test_a_session_folder_says_per_trial_which_marker_model(store, captures, tmp_path) -> None:
    out = tmp_path / "session"
    res = run("label", str(captures["full"]), str(captures["hh"]), "--motion", "gait", "--store", store,
              "-o", str(out))
    assert res.returncode == 0, res.stderr
    with (out / "summary.csv").open() as fh:
        rows = {Path(r["trial"]).name: r for r in csv.DictReader(fh)}
    full, hh = rows[captures["full"].name], rows["hh.c3d"]
    assert full["marker_model"] == "plug-in-gait-39" and full["why_marker_model"].startswith(CHOSEN)
    assert hh["marker_model"] == "helen-hayes-15"
    assert hh["why_marker_model"] == "the production model of gait (version 1)"
    assert f"{captures['full'].name}: {CHOSEN}" in res.stdout  # the table's note under it
