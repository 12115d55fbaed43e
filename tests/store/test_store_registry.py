"""The model store on SQLite and on the machine's real PostgreSQL: versions, aliases, artifacts."""

from __future__ import annotations

import multiprocessing as mp
from pathlib import Path

import pytest
import sqlalchemy as sa

from models_store import (
    AliasNotSetError,
    ArtifactCorruptError,
    NotFoundError,
    RollbackError,
    VersionInUseError,
    open_store,
    sha256_hex,
)
from models_store.db import current_revision, head_revision
from models_store.schema import artifacts, model_versions
from tests.support.store_schema import postgres_available, postgres_schema

BACKENDS = ["sqlite", pytest.param("postgres", marks=pytest.mark.services)]


@pytest.fixture(params=BACKENDS)
def store_url(request, tmp_path):
    if request.param == "sqlite":
        yield f"sqlite:///{tmp_path / 'store.db'}"
        return
    if not postgres_available():
        pytest.skip("PostgreSQL is not answering on 127.0.0.1:5432")
    with postgres_schema() as url:
        yield url


@pytest.fixture
def store(store_url):
    return open_store(store_url, install_default=False)


def test_fresh_store_is_migrated_to_head(store):
    assert current_revision(store.engine) == head_revision()
    names = set(sa.inspect(store.engine).get_table_names())
    assert {"motion_types", "model_versions", "aliases", "artifacts", "jobs", "trials", "api_keys"} <= names


def test_register_show_list(store):
    a = store.models.register(
        "gait",
        b"model-a",
        marker_model="helen-hayes-15",
        params={"k": 1},
        training_files=[{"name": "x.c3d", "sha256": "0" * 64}],
        metrics={"fa": 0.9},
    )
    b = store.models.register("gait", b"model-b", marker_model="helen-hayes-15", parent_version=a.version)
    assert (a.version, b.version) == (1, 2)
    assert a.artifact_sha256 == sha256_hex(b"model-a") and a.artifact_size == 7
    assert a.code_version and a.created.tzinfo is not None
    assert store.models.get("gait", 1).params == {"k": 1}
    assert store.models.get("gait", 1).metrics == {"fa": 0.9}
    assert store.models.get("gait", 2).parent_version == 1
    assert [v.version for v in store.models.list_versions("gait")] == [1, 2]
    (mt,) = store.models.list_motions()
    assert (mt.name, mt.n_versions, mt.aliases) == ("gait", 2, {})
    with pytest.raises(NotFoundError):
        store.models.get("gait", 3)
    with pytest.raises(NotFoundError):
        store.models.list_versions("running")
    with pytest.raises(NotFoundError):
        store.models.register("gait", b"c", marker_model="m", parent_version=9)


def test_promote_rollback_and_history(store):
    for i in range(3):
        store.models.register("gait", f"m{i}".encode(), marker_model="hh")
    with pytest.raises(AliasNotSetError):
        store.models.resolve("gait")
    for v in (1, 2, 3):
        store.models.promote("gait", v, reason={"by": "test"})
    assert store.models.resolve("gait").version == 3
    assert store.models.load_bytes("gait")[1] == b"m2"
    assert store.models.rollback("gait").version == 2
    assert store.models.rollback("gait").version == 1
    assert store.models.load_bytes("gait", "production")[1] == b"m0"
    with pytest.raises(RollbackError):
        store.models.rollback("gait")
    store.models.promote("gait", 3, "candidate")
    assert store.models.resolve("gait", "candidate").version == 3
    assert store.models.get("gait", 3).aliases == ("candidate",)
    actions = [(e.action, e.alias, e.from_version, e.to_version) for e in store.models.alias_history("gait")]
    assert actions == [
        ("promote", "production", None, 1),
        ("promote", "production", 1, 2),
        ("promote", "production", 2, 3),
        ("rollback", "production", 3, 2),
        ("rollback", "production", 2, 1),
        ("promote", "candidate", None, 3),
    ]
    assert store.production_versions() == {"gait": "1"}
    with pytest.raises(NotFoundError):
        store.models.promote("gait", 7)


def test_delete_refused_while_aliased(store):
    store.models.register("gait", b"one", marker_model="hh", alias="production")
    store.models.register("gait", b"two", marker_model="hh")
    with pytest.raises(VersionInUseError):
        store.models.delete("gait", 1)
    store.models.delete("gait", 2)
    assert [v.version for v in store.models.list_versions("gait")] == [1]
    with store.engine.connect() as conn:
        assert conn.execute(sa.select(artifacts.c.sha256)).scalars().all() == [sha256_hex(b"one")]
    # numbers are never reused for a different model: the next one is max + 1
    assert store.models.register("gait", b"three", marker_model="hh").version == 2


def test_corrupted_artifact_in_database_is_refused(store):
    store.models.register("gait", b"good bytes", marker_model="hh", alias="production")
    with store.engine.begin() as conn:
        conn.execute(artifacts.update().values(data=b"good bytez"))
    with pytest.raises(ArtifactCorruptError, match="corrupted"):
        store.models.load_bytes("gait")
    with pytest.raises(ArtifactCorruptError):
        store.models.load("gait")  # refused before the model loader ever sees the bytes


def test_artifact_directory_atomic_and_verified(store_url, tmp_path):
    adir = tmp_path / "artifacts"
    store = open_store(store_url, artifact_dir=adir, install_default=False)
    mv = store.models.register("gait", b"x" * 1000, marker_model="hh", alias="production")
    files = [p for p in adir.rglob("*") if p.is_file()]
    assert [p.name for p in files] == [f"{mv.artifact_sha256}.model"]  # no temporary file left behind
    with store.engine.connect() as conn:
        assert conn.execute(sa.select(artifacts.c.data)).scalar() is None  # bytes are not in the database
    assert store.models.load_bytes("gait")[1] == b"x" * 1000
    files[0].write_bytes(b"x" * 999 + b"y")
    with pytest.raises(ArtifactCorruptError):
        store.models.load_bytes("gait")
    files[0].unlink()
    with pytest.raises(ArtifactCorruptError, match="cannot be read"):
        store.models.load_bytes("gait")
    # a node without the shared directory configured refuses too, and says what to set
    with pytest.raises(ArtifactCorruptError, match="MOCAPLABEL_ARTIFACT_DIR"):
        open_store(store_url, install_default=False).models.load_bytes("gait")


def _register_many(url: str, worker: int, n: int, queue) -> None:
    store = open_store(url, install_default=False)
    out = []
    for i in range(n):
        mv = store.models.register(
            "gait", f"w{worker}-{i}".encode(), marker_model="hh", note=f"w{worker}-{i}"
        )
        out.append((mv.version, mv.note))
    queue.put(out)


def _run_processes(target, args_list) -> list:
    ctx = mp.get_context("spawn")
    queue = ctx.Queue()
    procs = [ctx.Process(target=target, args=(*args, queue)) for args in args_list]
    for p in procs:
        p.start()
    results = [queue.get(timeout=120) for _ in procs]
    for p in procs:
        p.join(timeout=60)
        assert p.exitcode == 0
    return results


def test_concurrent_registrations_get_distinct_complete_versions(store_url):
    open_store(store_url, install_default=False)  # migrate once, so the race is on registration only
    n_proc, n_each = 6, 4
    results = _run_processes(_register_many, [(store_url, w, n_each) for w in range(n_proc)])
    got = [item for r in results for item in r]
    versions = sorted(v for v, _ in got)
    assert versions == list(range(1, n_proc * n_each + 1))  # no duplicate, no gap
    store = open_store(store_url, install_default=False)
    for version, note in got:
        mv = store.models.get("gait", version)
        assert mv.note == note
        assert store.models.load_bytes("gait", version)[1] == note.encode()  # bytes complete and matching
    with store.engine.connect() as conn:
        assert (
            conn.execute(sa.select(sa.func.count()).select_from(model_versions)).scalar() == n_proc * n_each
        )


def _register_same_job(url: str, job_id: str, queue) -> None:
    store = open_store(url, install_default=False)
    queue.put(store.models.register("gait", b"same", marker_model="hh", source_job_id=job_id).version)


def test_concurrent_registrations_of_one_job_register_once(store_url):
    open_store(store_url, install_default=False)
    job_id = "5f0c8a60-1d7e-4a55-9d54-3a0c1f2e9b10"
    versions = _run_processes(_register_same_job, [(store_url, job_id)] * 4)
    assert versions == [1, 1, 1, 1]
    assert len(open_store(store_url, install_default=False).models.list_versions("gait")) == 1


def _open_only(url: str, queue) -> None:
    queue.put(current_revision(open_store(url, install_default=False).engine))


def test_concurrent_first_use_migrates_once(store_url):
    revisions = _run_processes(_open_only, [(store_url,)] * 4)
    assert revisions == [head_revision()] * 4


def test_names_are_checked(store):
    with pytest.raises(ValueError, match="motion name"):
        store.models.register("Gait Trials", b"x", marker_model="hh")
    with pytest.raises(ValueError, match="non-empty bytes"):
        store.models.register("gait", b"", marker_model="hh")


def test_default_model_install_mechanism(store_url):
    from models_store.default import DEFAULTS, default_model_files, install_default, shipped_marker_models

    shipped = shipped_marker_models("gait")
    assert shipped, "mocaplabel/data ships no gait model"
    assert shipped[0] == DEFAULTS["gait"][0], "the production default ships"
    store = open_store(store_url, install_default=True)
    versions = store.models.list_versions("gait")
    assert sorted(v.marker_model for v in versions) == sorted(shipped), "one version per shipped marker model"
    mv = store.models.resolve("gait", "production")
    files = default_model_files("gait")
    assert mv.marker_model == shipped[0] and mv.artifact_sha256 == sha256_hex(Path(files[0]).read_bytes())
    for v in versions:
        assert v.training_files, "a shipped model carries its lineage"
        assert all(f["sha256"] for f in v.training_files), "training files hashed from the data folder"
        assert v.metrics.get("held_out_subjects"), "and the figures it was shipped with"
    _, model = store.models.load("gait")  # verified and loadable: the README's first command can label
    assert model.marker_model.name.startswith(shipped[0]) and model.rules.occlusion_search
    assert model.subject_prior is not None, "shipped models adapt to the subject (issue 15: best by default)"
    from models_store.store import _installed

    _installed.clear()
    open_store(store_url, install_default=True)  # a second first-run installs nothing more
    assert len(store.models.list_versions("gait")) == len(shipped)
    assert install_default(store, "gait") == []


def test_a_store_with_versions_is_left_alone_and_install_shipped_adds_without_moving_aliases(store_url):
    """A store that has versions gets nothing on open (what its owner deleted stays deleted, and a lab
    calibration without production is never promoted); ``models install-shipped`` adds the shipped
    marker models it has no usable version of and moves no alias."""
    from click.testing import CliRunner

    from apps.cli import main
    from models_store.default import install_default, shipped_marker_models

    shipped = shipped_marker_models("gait")
    store = open_store(store_url, install_default=False)
    lab = store.models.register("gait", b"clinic A's model", marker_model=shipped[0],
                                params={"lab_calibration": {"clinic": "clinic-a"}})
    assert install_default(store, "gait") == []
    assert [v.version for v in store.models.list_versions("gait")] == [lab.version]
    res = CliRunner().invoke(main, ["models", "install-shipped", "--store", store_url])
    assert res.exit_code == 0, res.output
    got = store.models.list_versions("gait")
    assert sorted(v.marker_model for v in got[1:]) == sorted(shipped), "a lab calibration is not usable"
    assert not any(v.aliases for v in got), "no alias moved"
    assert "every shipped marker model is in the store already" in CliRunner().invoke(
        main, ["models", "install-shipped", "--store", store_url]).output
