"""``mocaplabel serve --demo`` on a fresh machine's defaults: SQLite store, Celery over kombu's SQLAlchemy
transport (no Redis, no PostgreSQL), the shipped gait model installed on first start, the bundled sample
labelled over HTTP, and every child process gone when the command ends."""

from __future__ import annotations

import os
import re
import subprocess
import sys

import numpy as np

from services.api.demo import DEFAULT_SAMPLE
from tests.conftest import ROOT
from tests.support.api_stack import free_port


def test_serve_demo_on_embedded_defaults(tmp_path):
    import ezc3d

    env = {k: v for k, v in os.environ.items() if not k.startswith("MOCAPLABEL_")}
    env.update(MOCAPLABEL_HOME=str(tmp_path / "home"), PYTHONPATH=str(ROOT))
    port = free_port()
    res = subprocess.run(
        [sys.executable, "-c", "from apps.cli import main; main()", "serve", "--port", str(port),
         "--rpc-port", "0", "--demo", "--exit-after-demo"],
        cwd=tmp_path, env=env, capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    out = res.stdout + res.stderr
    assert res.returncode == 0, out[-4000:]
    assert f"store sqlite:///{tmp_path / 'home' / 'store.db'}" in out
    assert f"broker sqlite:///{tmp_path / 'home' / 'broker.db'}" in out
    summary = re.search(r"demo: 300 frames at 150 Hz, 15 markers, coverage ([\d.]+)%", out)
    assert summary and float(summary.group(1)) > 90, out[-4000:]
    assert "demo: report: http" not in out  # --exit-after-demo: a URL would be dead when it is read
    worst = re.search(r"demo: least covered markers: (.*)", out)  # never a marker covered in every frame
    assert (worst is None) == ("demo: every marker labelled in every frame" in out), out[-4000:]
    assert worst is None or "100%" not in worst.group(1), worst.group(1)
    # a short summary: no access-log line from the demo's polling, no worker chatter
    assert len(out.splitlines()) < 20 and '"GET /v1/' not in out, out[-4000:]
    # written under the home, not into the folder serve was started in; the report saved, as its URL dies
    demo = tmp_path / "home" / "demo"
    assert not list(tmp_path.glob("*.c3d"))
    for worker in ("labelling-worker", "training-worker"):  # one worker per queue: labelling never waits
        log = demo / f"{worker}.log"
        assert f"starting {worker.replace('-', ' ')} (log: {log})" in out and log.stat().st_size
    assert f"demo: report saved to {demo / 'gait-sample.report.html'}" in out
    assert "<html" in (demo / "gait-sample.report.html").read_text().lower()
    labelled = demo / "gait-sample.labelled.c3d"
    src, dst = ezc3d.c3d(str(DEFAULT_SAMPLE)), ezc3d.c3d(str(labelled))
    assert dst["parameters"]["POINT"]["LABELS"]["value"][:3] == ["LASI", "RASI", "SACR"]
    np.testing.assert_array_equal(src["data"]["analogs"], dst["data"]["analogs"])
    # the worker child (named after the serve process) is gone with its parent
    ps = subprocess.run(["ps", "-eo", "args"], capture_output=True, text=True).stdout
    assert str(tmp_path / "home") not in ps
