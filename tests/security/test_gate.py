"""The evaluation gate on a real server: a training job that asks for ``alias: production`` with a model
trained on one trial (the issue's 18-second model that then labelled every upload 0 %) is refused, the
admin's promotion of it is refused with both versions' figures, and an admin's forcing is recorded."""

from __future__ import annotations

import dataclasses

import pytest

from models_store import gate
from models_store.audit import Principal
from tests.security.conftest import problem
from tests.support.worker_process import WorkerProcess

pytestmark = pytest.mark.services

ONE_TRIAL = "gait-walknorm/walkNorm_NP1001a16.c3d"
VALIDATION = "gait-walknorm/walkNorm_NP1013a06.c3d"  # the gate's held validation trial (settings default)


def _tiny_config() -> dict:
    """Fast settings cut further: a model trained in well under a minute, and a poor one."""
    from mocaplabel.training import TrainConfig

    small = {"max_per_kind": 40, "n_negatives": 400, "mining_rounds": 1, "mining_frames": 40}
    cfg = dataclasses.replace(TrainConfig.fast(), step=16, solver=small, partial_solver=small,
                              hit_rate_frames=40)
    return json_ready(dataclasses.asdict(cfg))


def json_ready(value):
    if isinstance(value, dict):
        return {k: json_ready(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [json_ready(v) for v in value]
    return value


@pytest.fixture(scope="module")
def refused_job(stack, tmp_path_factory):
    """An admin's training job on one trial asking for production: trained, registered, gate-refused."""
    production = stack.store.models.resolve("gait", "production").version
    body = {"params": {"files": [ONE_TRIAL], "alias": "production", "config": _tiny_config()}}
    r = stack.admin.post("/v1/models/gait/train", json=body)
    assert r.status_code == 202, r.text
    with WorkerProcess(stack.env, "train", log_dir=tmp_path_factory.mktemp("train-worker")) as worker:
        job = stack.wait(r.headers["Location"], timeout=600, client=stack.admin)
        assert job["status"] == "succeeded", (job, worker.log_tail())
    return job, production


def test_a_training_job_cannot_put_a_worse_model_in_production(stack, refused_job):
    job, production = refused_job
    result = job["result"]
    assert result["gate"]["promoted"] is False, result
    assert result["gate"]["candidate"]["missed"] > result["gate"]["production"]["missed"]
    assert stack.store.models.resolve("gait", "production").version == production
    (ev,) = gate.list_evaluations(stack.store, "gait", result["version"])
    assert not ev.passed and not ev.forced and ev.production_version == production
    assert [f["name"] for f in ev.validation["files"]] == [VALIDATION]
    assert ev.candidate["frames"] == ev.production["frames"] > 0  # the same frames for both


def test_promoting_the_worse_model_is_refused_with_both_figures(stack, refused_job, clinic_a):
    job, production = refused_job
    bad = str(job["result"]["version"])
    problem(clinic_a.post("/v1/models/gait/promote", json={"version": bad, "force": True}), 403)
    body = problem(stack.admin.post("/v1/models/gait/promote", json={"version": bad}), 409)
    assert body["type"].endswith("gate-refused")
    ev = body["evaluation"]
    assert ev["version"] == int(bad) and ev["production_version"] == production and not ev["passed"]
    assert {"fa", "fo"} <= set(ev["candidate"]) and {"fa", "fo"} <= set(ev["production"])
    assert "missed new" in ev["rule"]
    assert ev["validation"]["occlusions"] == 0 and ev["validation"]["ghosts"] == 2
    assert stack.store.models.resolve("gait", "production").version == production
    assert len(gate.list_evaluations(stack.store, "gait", int(bad))) == 2  # each attempt is recorded


def test_an_admin_may_force_it_and_the_forcing_is_recorded(stack, refused_job):
    job, production = refused_job
    bad = job["result"]["version"]
    r = stack.admin.post("/v1/models/gait/promote", json={"version": str(bad), "force": True})
    try:
        assert r.status_code == 200 and r.json()["production"] == str(bad), r.text
        last = gate.list_evaluations(stack.store, "gait", bad)[-1]
        assert last.forced and not last.passed and last.by.startswith("test-admin")
        event = stack.store.models.alias_history("gait")[-1]
        assert (event.alias, event.to_version, event.reason["forced"]) == ("production", bad, True)
        assert event.reason["evaluation"] == last.id
        entries = stack.admin.get("/v1/audit", params={"action": "model.promote.forced"}).json()
        assert entries and entries[0]["target"] == f"gait/v{bad}" and entries[0]["key_name"] == "test-admin"
        assert entries[0]["detail"]["evaluation"] == last.id
    finally:
        r = stack.admin.post("/v1/models/gait/rollback")
        assert r.status_code == 200 and r.json()["production"] == str(production), r.text
    rollbacks = stack.admin.get("/v1/audit", params={"action": "model.rollback"}).json()
    assert rollbacks[0]["target"] == f"gait/v{production}"


def test_an_equal_model_passes_and_a_model_trained_on_the_validation_set_is_refused(stack):
    from models_store.default import default_model_files
    from models_store.registry import file_hashes
    from models_store.settings import Settings

    shipped = default_model_files("gait")[0].read_bytes()
    production = stack.store.models.resolve("gait", "production").version
    same = stack.store.models.register("gait", shipped, marker_model="helen-hayes-15")
    r = stack.admin.post("/v1/models/gait/promote", json={"version": str(same.version)})
    assert r.status_code == 200, r.text
    assert gate.list_evaluations(stack.store, "gait", same.version)[-1].passed
    root = Settings().data_dir
    leaked = stack.store.models.register(
        "gait", shipped, marker_model="helen-hayes-15",
        training_files=file_hashes([root / VALIDATION], root=root),
    )
    body = problem(stack.admin.post("/v1/models/gait/promote", json={"version": str(leaked.version)}), 409)
    assert "trained on validation trials" in body["detail"]
    stack.admin.post("/v1/models/gait/promote", json={"version": str(production)}).raise_for_status()


@pytest.fixture
def own_store(tmp_path):
    """A store of its own on PostgreSQL (a throw-away schema), for gate tests that change production."""
    from models_store import open_store
    from tests.support.store_schema import postgres_available, postgres_schema

    if not postgres_available():
        pytest.skip("needs PostgreSQL on 127.0.0.1:5432")
    with postgres_schema(prefix="gate") as url:
        yield lambda install: open_store(url, artifact_dir=tmp_path / "artifacts", install_default=install)


def _shipped(marker_model: str) -> bytes:
    from models_store.default import default_model_files

    return default_model_files("gait", marker_model)[0].read_bytes()


ADMIN = Principal("test-admin", None, True)


def test_a_candidate_is_compared_with_the_production_of_its_own_marker_model(own_store):
    """Production is helen-hayes-15; a plug-in-gait-39 candidate is measured beside the shipped
    plug-in-gait-39 model that serves its uploads, on the same frames, not beside the 15-marker one (which
    misses far fewer of its own markers and would refuse any full-body model)."""
    store = own_store(True)  # the shipped models: helen-hayes-15 production, plug-in-gait-39 beside it
    assert store.models.resolve("gait", "production").marker_model == "helen-hayes-15"
    serving = store.models.resolve_for("gait", "plug-in-gait-39").version
    candidate = store.models.register("gait", _shipped("plug-in-gait-39"), marker_model="plug-in-gait-39")
    ev = gate.evaluate_for_production(store, "gait", candidate.version, ADMIN)
    assert ev.production_version == serving != store.models.resolve("gait", "production").version
    assert ev.candidate == ev.production and ev.candidate["frames"] > 0  # the same model on the same frames
    assert ev.passed, ev.rule
    # and one of the production's own marker model still meets production
    hh = store.models.register("gait", _shipped("helen-hayes-15"), marker_model="helen-hayes-15")
    ev = gate.evaluate_for_production(store, "gait", hh.version, ADMIN)
    assert ev.production_version == store.models.resolve("gait", "production").version and ev.passed


def test_a_marker_model_with_no_production_passes_on_its_own_but_takes_production_only_by_force(own_store):
    """The motion's only other model is the 15-marker production: a first plug-in-gait-39 model has
    nothing of its own marker model to meet and passes on its own figures (so uploads naming it may get
    it), but promoting it would make it label every upload and gRPC frame naming no marker model: that
    takes an admin's force, and the audit log says production changed marker model."""
    store = own_store(False)
    hh = store.models.register("gait", _shipped("helen-hayes-15"), marker_model="helen-hayes-15")
    store.models.promote("gait", hh.version, "production", reason={"by": "test setup"})
    full = store.models.register("gait", _shipped("plug-in-gait-39"), marker_model="plug-in-gait-39")
    with pytest.raises(gate.GateRefusedError, match="production is v1 of marker model helen-hayes-15") as exc:
        gate.promote(store, "gait", full.version, ADMIN)
    ev = exc.value.evaluation
    assert ev.production_version is None and ev.production is None and ev.passed
    assert ev.rule == "no production version for marker model plug-in-gait-39: accept"
    assert ev.candidate["frames"] > 0
    assert store.models.resolve("gait", "production").version == hh.version
    assert store.models.resolve_for("gait", "plug-in-gait-39").version == full.version
    mv, _ = gate.promote(store, "gait", full.version, ADMIN, force=True)
    assert mv.version == full.version == store.models.resolve("gait", "production").version
    entry = store.audit.list(action="model.promote")[0]  # newest first
    assert entry.action == "model.promote.forced" and entry.detail["from"] == hh.version
    assert entry.detail["marker_model"] == "helen-hayes-15 -> plug-in-gait-39"
