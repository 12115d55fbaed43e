"""docker-compose.yml is valid and consistent with the settings the code reads.

No Docker is needed: the file is parsed, its ``${VAR:-default}`` references expanded, and every
``MOCAPLABEL_*`` variable it sets is fed to the pydantic-settings classes that will read it in the
containers, so a renamed or mistyped setting fails here instead of being silently ignored there.
When a ``docker`` binary is present, ``docker compose config`` must accept the file too.
"""

from __future__ import annotations

import importlib
import os
import re
import shutil
import subprocess

import pytest
import yaml

from tests.conftest import ROOT

COMPOSE = ROOT / "docker-compose.yml"
REQUIRED = {"api", "rpc", "worker-label", "worker-train", "beat", "redis", "postgres"}
APP = REQUIRED - {"redis", "postgres"}


def _expand(value: str) -> str:
    return re.sub(r"\$\{(\w+):-([^}]*)\}", lambda m: os.environ.get(m.group(1), m.group(2)), value)


@pytest.fixture(scope="module")
def compose() -> dict:
    return yaml.safe_load(COMPOSE.read_text())


def _env(service: dict) -> dict[str, str]:
    env = service.get("environment") or {}
    if isinstance(env, list):
        env = dict(item.split("=", 1) for item in env)
    return {k: _expand(str(v)) for k, v in env.items()}


def test_services_and_healthchecks(compose):
    services = compose["services"]
    assert set(services) >= REQUIRED
    for name, svc in services.items():
        test = (svc.get("healthcheck") or {}).get("test")
        assert test, f"{name} has no healthcheck"
    for name in APP:
        deps = services[name]["depends_on"]
        assert deps["postgres"]["condition"] == "service_healthy", name
        assert deps["redis"]["condition"] == "service_healthy", name


def test_volumes_are_declared_and_shared(compose):
    declared = set(compose["volumes"])
    for name, svc in compose["services"].items():
        for vol in svc.get("volumes", []):
            source = vol.split(":", 1)[0]
            assert source in declared or source.startswith(("/", ".")), f"{name}: undeclared volume {source}"
    # Every node that loads or writes model artifacts sees the same folder.
    for name in APP:
        svc = compose["services"][name]
        art = _env(svc)["MOCAPLABEL_ARTIFACT_DIR"]
        assert any(v.split(":")[1] == art for v in svc["volumes"]), f"{name} does not mount {art}"


def test_environment_is_read_by_the_settings(compose, monkeypatch):
    from models_store.settings import Settings
    from services.api.config import ApiSettings
    from services.rpc.settings import RpcSettings

    known = {f"MOCAPLABEL_{f.upper()}" for f in Settings.model_fields}
    known |= {f"MOCAPLABEL_{f.upper()}" for f in ApiSettings.model_fields}
    known |= {f"MOCAPLABEL_RPC_{f.upper()}" for f in RpcSettings.model_fields}
    for name in APP:
        env = _env(compose["services"][name])
        unknown = {k for k in env if k.startswith("MOCAPLABEL_")} - known
        assert not unknown, f"{name} sets variables no settings class reads: {sorted(unknown)}"
        for key in list(os.environ):
            if key.startswith("MOCAPLABEL_"):
                monkeypatch.delenv(key)
        for k, v in env.items():
            monkeypatch.setenv(k, v)
        s = Settings()  # validates every value
        assert s.database_url.startswith("postgresql+psycopg://") and "@postgres:5432/" in s.database_url
        assert s.broker_url.startswith("redis://redis:6379")
        ApiSettings()
        RpcSettings()
        cmd = compose["services"][name]["command"]
        if name.startswith("worker-"):
            queue = cmd[cmd.index("-Q") + 1]
            assert queue == (s.label_queue if name == "worker-label" else s.train_queue), name


def test_commands_point_at_real_code(compose):
    services = compose["services"]
    for name in ("worker-label", "worker-train", "beat"):
        cmd = services[name]["command"]
        module, attr = cmd[cmd.index("-A") + 1].split(":")
        assert importlib.util.find_spec(module) is not None, f"{name}: {module} not found"
        assert attr == "app"
    api = services["api"]["command"]
    module = api[api.index("uvicorn") + 1].split(":")[0]
    assert hasattr(importlib.import_module(module), "create_app")
    port = api[api.index("--port") + 1]
    assert any(str(p).endswith(f":{port}") for p in services["api"]["ports"])
    rpc_port = _env(services["rpc"])["MOCAPLABEL_RPC_PORT"]
    assert any(str(p).endswith(f":{rpc_port}") for p in services["rpc"]["ports"])
    assert services["rpc"]["command"][:2] == ["mocaplabel", "rpc"]
    assert (ROOT / "Dockerfile").is_file()
    assert "pg_isready" in str(services["postgres"]["healthcheck"]["test"])
    assert "ping" in str(services["redis"]["healthcheck"]["test"])


def test_docker_compose_accepts_the_file():
    docker = shutil.which("docker")
    if docker is None or subprocess.run([docker, "compose", "version"], capture_output=True).returncode != 0:
        pytest.skip("docker compose is not installed here; the structural checks above still ran")
    res = subprocess.run(
        [docker, "compose", "-f", str(COMPOSE), "config", "-q"], capture_output=True, text=True
    )
    assert res.returncode == 0, res.stderr


def test_only_the_api_and_rpc_are_published_and_only_on_loopback(compose):
    """Patient data behind the API: nothing else reachable from the network, and by default not even
    the API itself beyond the host (a reverse proxy or an explicit bind address opens it)."""
    services = compose["services"]
    published = {name for name, svc in services.items() if svc.get("ports")}
    assert published == {"api", "rpc"}, published
    for name in ("postgres", "redis"):
        assert not services[name].get("expose") and not services[name].get("network_mode"), name
    for name in published:
        for port in services[name]["ports"]:
            spec = _expand(str(port))
            host = spec.rsplit(":", 2)[0] if spec.count(":") >= 2 else "0.0.0.0"
            assert host in ("127.0.0.1", "::1", "[::1]"), f"{name} publishes {spec} beyond loopback"
