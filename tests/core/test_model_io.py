"""Model files: exact round trip, checksum and version enforced, no half writes."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from mocaplabel import model_io
from mocaplabel.errors import ModelFormatError
from mocaplabel.labelling import Labeller


def test_round_trip_labels_identically(small_model, small_model_path: Path, tmp_path: Path) -> None:
    out = tmp_path / "copy.model"
    model_io.save(small_model, out)
    again = model_io.load(out)
    assert model_io.dumps(again) == model_io.dumps(small_model)
    a, b = small_model.solvers[0], again.solvers[0]
    for name in ("kinds_", "idx_", "lo_", "hi_", "order_", "mean_", "std_", "score_precision_"):
        assert np.array_equal(getattr(a, name), getattr(b, name)), name
    rng = np.random.default_rng(0)
    cloud = rng.uniform(-500, 500, size=(15, 3))
    assert np.array_equal(Labeller(small_model).label_frame(cloud).assignment,
                          Labeller(again).label_frame(cloud).assignment)
    doc = json.loads(small_model_path.read_bytes())
    assert doc["format"] == "mocaplabel-model" and doc["version"] == 1 and len(doc["sha256"]) == 64


def _resign(doc: dict, path: Path) -> Path:
    import hashlib

    body = json.dumps(doc["payload"], sort_keys=True, separators=(",", ":"), allow_nan=False).encode()
    doc["sha256"] = hashlib.sha256(body).hexdigest()
    path.write_text(json.dumps(doc))
    return path


def test_new_settings_round_trip_and_older_files_behave_as_before(small_model_path: Path,
                                                                  tmp_path: Path) -> None:
    doc = json.loads(small_model_path.read_bytes())
    assert doc["payload"]["solvers"][0]["fallback_widen"] == model_io.load(small_model_path).solvers[0] \
        .fallback_widen > 1.0
    del doc["payload"]["solvers"][0]["fallback_widen"]  # as written before the wide tier existed
    del doc["payload"]["solvers"][0]["score_precision"]  # ... and before the covariance score
    old = model_io.load(_resign(doc, tmp_path / "old.model"))
    assert old.solvers[0].fallback_widen == 1.0 and old.solvers[0].fallback_plan_ is None
    assert old.solvers[0].score_precision_ is None
    cloud = np.random.default_rng(1).uniform(-500, 500, size=(15, 3))
    sols = np.array([np.arange(15), np.roll(np.arange(15), 1)])
    z = old.solvers[0].scores(cloud, sols)  # the diagonal score still works
    assert z.shape == (2,) and np.isfinite(z).all()


@pytest.mark.parametrize("rules", [[], {"occlusion_search": True, "max_hidden": "5"},
                                   {"occlusion_labellings": 0}, {"min_margin": -0.5}, {"full_check": 1}])
def test_checksummed_but_wrong_labelling_rules_are_refused(small_model_path: Path, tmp_path: Path,
                                                           rules: object) -> None:
    """The rules live in the checksummed meta and size the compiled searches' arrays: a wrong type or
    range must be refused at load, not fail (or silently truncate) on every frame."""
    doc = json.loads(small_model_path.read_bytes())
    doc["payload"]["meta"]["labelling_rules"] = rules
    with pytest.raises(ModelFormatError, match="labelling rule"):
        model_io.load(_resign(doc, tmp_path / "rules.model"))


def test_corrupted_model_is_refused(small_model_path: Path, tmp_path: Path) -> None:
    doc = json.loads(small_model_path.read_bytes())
    doc["payload"]["solvers"][0]["lo"][0] -= 1.0
    bad = tmp_path / "bad.model"
    bad.write_text(json.dumps(doc))
    with pytest.raises(ModelFormatError, match="checksum"):
        model_io.load(bad)


@pytest.mark.parametrize(
    ("content", "message"),
    [(b"\x00\x01pickle", "not valid JSON"), (b'{"format": "other"}', "not a mocaplabel model"),
     (b'{"format": "mocaplabel-model", "version": 99}', "version 99")],
)
def test_foreign_files_are_refused(tmp_path: Path, content: bytes, message: str) -> None:
    path = tmp_path / "x.model"
    path.write_bytes(content)
    with pytest.raises(ModelFormatError, match=message):
        model_io.load(path)


def test_missing_model_file_is_a_clear_error(tmp_path: Path) -> None:
    with pytest.raises(ModelFormatError, match="cannot read model"):
        model_io.load(tmp_path / "absent.model")


@pytest.mark.parametrize(
    ("field", "value", "message"),
    [("n_model", 3, "n_model"), ("kinds", "bad-kind", "geometric function"),
     ("idx", "out-of-range", "indices"), ("fallback_widen", 0.5, "fallback_widen"),
     ("fallback_widen", "wide", "fallback_widen"), ("score_precision", "short", "score_precision"),
     ("score_precision", "indefinite", "positive definite"),
     ("fallback_max_violations", -1, "fallback_max_violations")],
)
def test_checksummed_but_inconsistent_model_is_refused(small_model_path: Path, tmp_path: Path, field: str,
                                                       value: object, message: str) -> None:
    """A file can carry a valid checksum and still be inconsistent (a bug, or a hand-made file): the
    compiled search would index out of bounds, so loading must refuse it."""
    doc = json.loads(small_model_path.read_bytes())
    solver = doc["payload"]["solvers"][0]
    if value == "bad-kind":
        solver["kinds"][0] = 42
    elif value == "out-of-range":
        solver["idx"][0][0] = 99
    elif value == "short":
        solver["score_precision"] = solver["score_precision"][:-1]
    elif value == "indefinite":
        solver["score_precision"] = [-abs(x) for x in solver["score_precision"]]
    else:
        solver[field] = value
    with pytest.raises(ModelFormatError, match=message):
        model_io.load(_resign(doc, tmp_path / "inconsistent.model"))
