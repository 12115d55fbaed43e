"""A motion keeps one model per marker model: ``label --motion gait --markers M`` picks M's."""

from __future__ import annotations

import pytest

from models_store import NotFoundError, open_store


@pytest.fixture
def store(tmp_path):
    return open_store(f"sqlite:///{tmp_path / 'store.db'}", install_default=False)


def test_each_marker_model_resolves_to_its_own_version(store) -> None:
    hh = store.models.register("gait", b"hh-1", marker_model="helen-hayes-15")
    pig = store.models.register("gait", b"pig-1", marker_model="plug-in-gait-39")
    pig2 = store.models.register("gait", b"pig-2", marker_model="plug-in-gait-39")
    store.models.promote("gait", hh.version)
    r = store.models.resolve_for
    assert r("gait", "helen-hayes-15").version == hh.version  # production is a Helen Hayes model
    assert r("gait", "plug-in-gait-39").version == pig2.version  # production is not: the newest PiG one
    assert r("gait", "plug-in-gait-39", pig.version).version == pig.version
    mv, data = store.models.load_bytes("gait", "production", "plug-in-gait-39")
    assert (mv.version, data) == (pig2.version, b"pig-2")
    with pytest.raises(NotFoundError, match="is for marker model helen-hayes-15"):
        r("gait", "plug-in-gait-39", hh.version)
    with pytest.raises(NotFoundError, match="no model for marker model 'plug-in-gait-lower-16'"):
        r("gait", "plug-in-gait-lower-16")
    with pytest.raises(NotFoundError, match="unknown motion"):
        r("running", "helen-hayes-15")
