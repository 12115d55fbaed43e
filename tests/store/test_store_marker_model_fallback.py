"""Which version an upload naming a marker model gets (``resolve_for``), on SQLite and PostgreSQL.

Only the default ``production`` falls back to another version, and never to one clinic's lab calibration
or to a version the evaluation gate refused; an explicit version or alias is honoured or refused with
the error the same request without a marker model gets (review of issue 15's fallback).
"""

from __future__ import annotations

import pytest

from models_store import AliasNotSetError, NotFoundError
from models_store.db import utcnow
from models_store.errors import MarkerModelNotFoundError
from models_store.schema import evaluations

HH, PIG = "helen-hayes-15", "plug-in-gait-39"



def _evaluated(store, version: int, passed: bool, forced: bool = False) -> None:
    """An evaluation row as ``models_store.gate.evaluate_for_production`` records it (the gate itself
    needs validation trials and models that label; what is tested here is what the store does with its
    verdict)."""
    with store.engine.begin() as conn:
        conn.execute(
            evaluations.insert().values(
                motion="gait",
                version=version,
                production_version=1,
                validation={"files": []},
                candidate_metrics={"fa": 0.9},
                production_metrics={"fa": 0.9},
                passed=passed,
                rule="test verdict",
                forced=forced,
                by="test (admin)",
                created=utcnow(),
            )
        )


def _lab_calibration(store, clinic: str, base: int):
    """A version registered as workers/calibrate.py registers one: candidate, lineage in params."""
    return store.models.register(
        "gait",
        f"lab-{clinic}".encode(),
        marker_model=PIG,
        alias="candidate",
        parent_version=base,
        params={
            "lab_calibration": {"clinic": clinic, "trial_ids": ["t1"], "base_version": base, "variants": 2},
            "n_trials": 9,
        },
    )


def test_an_explicit_alias_or_version_is_never_substituted(store) -> None:
    hh = store.models.register("gait", b"hh", marker_model=HH, alias="production")
    pig = store.models.register("gait", b"pig", marker_model=PIG)
    r = store.models.resolve_for
    assert r("gait", PIG).version == pig.version  # the default: production is HH's, fallback to PiG's
    for alias in ("candidate", "prodution"):  # unset or mistyped: what the request without it gets
        with pytest.raises(AliasNotSetError) as plain:
            store.models.resolve("gait", alias)
        with pytest.raises(AliasNotSetError) as named:
            r("gait", PIG, alias)
        assert str(named.value) == str(plain.value)
    store.models.promote("gait", hh.version, "candidate")
    with pytest.raises(
        NotFoundError,
        match=r"version 1 \(candidate\) is for marker model helen-hayes-15, "
        r"not plug-in-gait-39",
    ) as exc:
        r("gait", PIG, "candidate")
    assert not isinstance(exc.value, MarkerModelNotFoundError)
    with pytest.raises(NotFoundError, match="version 1 is for marker model helen-hayes-15"):
        r("gait", PIG, 1)
    with pytest.raises(NotFoundError, match="gait has no version 7"):
        r("gait", PIG, "7")
    store.models.promote("gait", pig.version, "candidate")
    assert r("gait", PIG, "candidate").version == pig.version
    mv, data = store.models.load_bytes("gait", "candidate", PIG)
    assert (mv.version, data) == (pig.version, b"pig")


def test_the_fallback_never_takes_a_lab_calibration(store) -> None:
    store.models.register("gait", b"hh", marker_model=HH, alias="production")
    pig = store.models.register("gait", b"pig", marker_model=PIG)
    lab = _lab_calibration(store, "clinic-a", pig.version)
    assert lab.version > pig.version
    assert store.models.resolve_for("gait", PIG).version == pig.version
    assert store.models.marker_model_versions("gait") == {HH: 1, PIG: pig.version}
    # clinic A asking for its candidate by alias still gets it: an explicit ref is honoured
    assert store.models.resolve_for("gait", PIG, "candidate").version == lab.version
    cli = store.models.register(  # as `mocaplabel calibrate --register` records it
        "gait", b"lab-cli", marker_model=PIG, params={"lab_calibration": True, "variants": 2}
    )
    assert store.models.resolve_for("gait", PIG).version == pig.version
    _evaluated(store, pig.version, passed=False)
    with pytest.raises(MarkerModelNotFoundError) as exc:
        store.models.resolve_for("gait", PIG)
    assert f"v{cli.version} is a lab calibration; v{lab.version} is clinic-a's lab calibration" in str(
        exc.value
    )


def test_only_lab_calibrations_is_404_naming_what_exists(store) -> None:
    store.models.register("gait", b"hh", marker_model=HH, alias="production")
    lab = _lab_calibration(store, "clinic-a", 1)
    assert lab.marker_model == PIG
    with pytest.raises(MarkerModelNotFoundError) as exc:
        store.models.resolve_for("gait", PIG)
    assert exc.value.available == [HH]
    assert f"v{lab.version} is clinic-a's lab calibration" in str(exc.value)
    assert "it has models for: helen-hayes-15" in str(exc.value)
    assert store.models.marker_model_versions("gait") == {HH: 1}
    assert f"`mocaplabel train --motion gait --markers {PIG} FILES`" in str(exc.value)
    with pytest.raises(MarkerModelNotFoundError) as exc:  # a name train would refuse too: no train hint
        store.models.resolve_for("gait", "nope")
    assert "'nope' is not a built-in marker model either (built in: " in str(exc.value)
    assert "mocaplabel train" not in str(exc.value)


def test_the_fallback_prefers_gate_passed_or_once_production_and_skips_refused(store) -> None:
    store.models.register("gait", b"hh", marker_model=HH, alias="production")
    v2 = store.models.register("gait", b"pig-2", marker_model=PIG).version
    v3 = store.models.register("gait", b"pig-3", marker_model=PIG).version
    v4 = store.models.register("gait", b"pig-4", marker_model=PIG).version
    r = store.models.resolve_for
    assert r("gait", PIG).version == v4  # none evaluated: the newest
    _evaluated(store, v4, passed=False)
    assert r("gait", PIG).version == v3  # v4 refused by the gate
    store.models.promote("gait", v2)  # v2 has been production ...
    store.models.promote("gait", 1)  # ... and production is HH's again
    assert r("gait", PIG).version == v2  # once production beats the never-evaluated v3
    _evaluated(store, v3, passed=True)
    assert r("gait", PIG).version == v3  # both trusted: the newer
    _evaluated(store, v4, passed=False, forced=True)  # an admin forced it past the gate
    assert r("gait", PIG).version == v4
    _evaluated(store, v3, passed=False)
    _evaluated(store, v4, passed=False)
    _evaluated(store, v2, passed=False)
    with pytest.raises(MarkerModelNotFoundError) as exc:
        r("gait", PIG)
    msg = str(exc.value)
    assert all(f"v{v} was refused by the gate" in msg for v in (v2, v3, v4)), msg
    assert exc.value.available == [HH]


def test_production_of_that_marker_model_is_taken_as_it_is(store) -> None:
    """Production itself is no fallback: a lab calibration promoted through the gate is everyone's."""
    store.models.register("gait", b"hh", marker_model=HH)
    lab = _lab_calibration(store, "clinic-a", 1)
    store.models.promote("gait", lab.version)
    assert store.models.resolve_for("gait", PIG).version == lab.version
    assert store.models.resolve_for("gait", HH).version == 1  # never evaluated, not refused
    with pytest.raises(MarkerModelNotFoundError, match="no model for marker model 'plug-in-gait-lower-16'"):
        store.models.resolve_for("gait", "plug-in-gait-lower-16")


def test_a_reused_version_number_does_not_inherit_the_deleted_versions_verdict(store) -> None:
    """Deleting the newest version frees its number; the gate's verdict on the deleted one stays in
    ``evaluations`` (the audit record) but is not the new version's."""
    store.models.register("gait", b"hh", marker_model=HH, alias="production")
    old = store.models.register("gait", b"pig-old", marker_model=PIG)
    _evaluated(store, old.version, passed=False)
    store.models.delete("gait", old.version)
    new = store.models.register("gait", b"pig-new", marker_model=PIG)
    assert new.version == old.version
    assert store.models.resolve_for("gait", PIG).version == new.version
