"""``mocaplabel models ...`` on a real store file."""

from __future__ import annotations

from click.testing import CliRunner

from apps.cli import main
from models_store import open_store


def test_models_commands(tmp_path, monkeypatch):
    url = f"sqlite:///{tmp_path / 'store.db'}"
    monkeypatch.setenv("MOCAPLABEL_INSTALL_DEFAULT_MODEL", "false")
    store = open_store(url, install_default=False)
    # real models (the shipped one, twice): promotion to production evaluates them through the gate
    from models_store.default import default_model_files

    shipped = default_model_files("gait")[0].read_bytes()
    for _ in range(2):
        store.models.register("gait", shipped, marker_model="helen-hayes-15")
    run = CliRunner().invoke
    out = run(main, ["models", "list", "--store", url])
    assert out.exit_code == 0 and "gait" in out.output and "-" in out.output
    assert run(main, ["models", "promote", "gait", "1", "--store", url]).exit_code == 0
    out = run(main, ["models", "promote", "gait", "2", "--store", url])
    assert out.output.strip() == "gait production -> v2"
    out = run(main, ["models", "show", "gait", "--store", url])
    assert out.exit_code == 0 and "production" in out.output.splitlines()[2]
    out = run(main, ["models", "show", "gait", "production", "--store", url, "--json"])
    assert '"version": 2' in out.output
    out = run(main, ["models", "delete", "gait", "2", "--store", url])
    assert out.exit_code == 2 and "promote another version first" in out.output
    assert run(main, ["models", "rollback", "gait", "--store", url]).output.strip() == "gait production -> v1"
    assert run(main, ["models", "delete", "gait", "2", "--store", url]).exit_code == 0
    out = run(main, ["models", "show", "Bad Name", "--store", url])
    assert out.exit_code == 2 and "unknown motion type" in out.output
    out = run(main, ["models", "promote", "gait", "1", "--alias", "Bad Alias", "--store", url])
    assert out.exit_code == 2 and "not allowed" in out.output
    out = run(main, ["models", "rollback", "gait", "--store", url])
    assert out.exit_code == 2 and "no earlier version" in out.output
    assert run(main, ["worker", "--help"]).exit_code == 0


def test_models_show_aligns_the_shipped_marker_models(tmp_path):
    """A fresh store gets the three shipped gait models; plug-in-gait-lower-16 (21 characters) no longer
    pushes its row's parent, sha256 and aliases out of their columns."""
    url = f"sqlite:///{tmp_path / 'store.db'}"
    out = CliRunner().invoke(main, ["models", "show", "gait", "--store", url])
    assert out.exit_code == 0, out.output
    head, *rows = out.output.splitlines()
    assert any("plug-in-gait-lower-16" in r for r in rows) and len(rows) == 3
    col = head.index("sha256")
    for r in rows:
        sha = r.split()[-2]  # version, date, time, marker model, parent, sha256, aliases
        assert r.index(sha) == col, out.output
