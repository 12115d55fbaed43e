"""One worker command line: `mocaplabel worker`, `mocaplabel serve` and the tests' worker processes all
build it with ``workers.command.worker_argv``, and the command it builds starts a real worker."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
from click.testing import CliRunner

from workers.command import worker_argv


def test_worker_cli_execs_the_one_command_line(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from apps.cli import main

    monkeypatch.setenv("MOCAPLABEL_HOME", str(tmp_path / "home"))
    monkeypatch.setenv("MOCAPLABEL_LABEL_QUEUE", "label-x")
    monkeypatch.setenv("MOCAPLABEL_TRAIN_QUEUE", "train-x")
    seen: list[list[str]] = []
    monkeypatch.setattr(os, "execv", lambda _exe, argv: seen.append(argv))
    res = CliRunner().invoke(main, ["worker", "-Q", "label,train", "-c", "3", "-n", "w1@h", "--beat"])
    assert res.exit_code == 0, res.output
    schedule = tmp_path / "home" / "celerybeat-schedule"
    assert seen == [
        worker_argv(["label-x", "train-x"], concurrency=3, hostname="w1@h", beat_schedule=schedule)
    ]
    assert seen[0][:6] == [sys.executable, "-m", "celery", "-A", "workers.app:app", "worker"]
    assert seen[0][seen[0].index("-Q") + 1] == "label-x,train-x"
    assert seen[0][seen[0].index("--schedule") + 1] == str(schedule) and "-B" in seen[0]


def test_serve_runs_the_label_worker_with_the_beat_and_one_training_process(tmp_path: Path) -> None:
    from apps.cli.serve import worker_argv as serve_worker_argv
    from tests.support.worker_process import settings_from_env

    settings = settings_from_env({"MOCAPLABEL_HOME": str(tmp_path), "MOCAPLABEL_LABEL_QUEUE": "lq",
                                  "MOCAPLABEL_TRAIN_QUEUE": "tq"})  # fmt: skip
    label, train = serve_worker_argv(settings, 2, "label"), serve_worker_argv(settings, 5, "train")
    assert label[:5] == ["-m", "celery", "-A", "workers.app:app", "worker"]  # `_child` adds the interpreter
    assert (label[label.index("-Q") + 1], label[label.index("--concurrency") + 1]) == ("lq", "2")
    assert label[label.index("--schedule") + 1] == str(tmp_path / "celerybeat-schedule")
    assert (train[train.index("-Q") + 1], train[train.index("--concurrency") + 1]) == ("tq", "1")
    assert "-B" not in train


def test_standalone_worker_drops_gossip_mingle_and_heartbeat() -> None:
    argv = worker_argv(["q"], standalone=True, pool="prefork")
    assert {"--without-gossip", "--without-mingle", "--without-heartbeat"} <= set(argv)
    assert argv[argv.index("--pool") + 1] == "prefork" and "-B" not in argv
    with pytest.raises(ValueError, match="at least one queue"):
        worker_argv([])


def test_the_built_command_line_is_one_celery_accepts(tmp_path: Path) -> None:
    """Celery parses every flag the builder writes (``--help`` after them exits 0 only if it does)."""
    argv = worker_argv(["q1", "q2"], concurrency=1, hostname="x@h", loglevel="WARNING", pool="prefork",
                       standalone=True, beat_schedule=tmp_path / "beat")  # fmt: skip
    res = subprocess.run([*argv, "--help"], capture_output=True, text=True, timeout=120,
                         cwd=Path(__file__).resolve().parents[2])  # fmt: skip
    assert res.returncode == 0, res.stderr
    assert "--without-mingle" in res.stdout
