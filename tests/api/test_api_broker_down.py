"""With the job queue unreachable, an upload is kept and answered 503 problem+json, not a 500."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]

SCRIPT = r'''
import json, os, sys
from pathlib import Path
from fastapi.testclient import TestClient
from services.api.config import ApiSettings
from services.api.main import create_app
home = Path(sys.argv[1])
app = create_app(ApiSettings(spool_dir=home / "spool"))
with TestClient(app, raise_server_exceptions=False) as c:
    _rec, key = app.state.backend.store.api_keys.create("t", clinic="clinic-t")
    sample = Path("services/api/samples/gait-sample.c3d").read_bytes()
    r = c.post("/v1/trials", files={"file": ("s.c3d", sample)}, data={"motion": "gait"},
               headers={"Authorization": f"Bearer {key}"})
    job = c.get(r.json().get("job", "/v1/jobs/none"),
                headers={"Authorization": f"Bearer {key}"}).json() if r.status_code == 503 else {}
    print(json.dumps({"status": r.status_code, "type": r.headers.get("content-type"), "body": r.json(),
                      "job_status": job.get("status")}))
'''


def test_upload_with_the_broker_down_is_a_503_and_the_job_is_kept(tmp_path: Path) -> None:
    env = {"MOCAPLABEL_HOME": str(tmp_path), "MOCAPLABEL_BROKER_URL": "redis://127.0.0.1:1/0",
           "MOCAPLABEL_RESULT_BACKEND": "redis://127.0.0.1:1/0", "PATH": "/usr/bin:/bin"}
    res = subprocess.run([sys.executable, "-c", SCRIPT, str(tmp_path)], cwd=ROOT, env=env,
                         capture_output=True, text=True, timeout=180)
    assert res.returncode == 0, res.stderr[-2000:]
    out = json.loads(res.stdout.strip().splitlines()[-1])
    assert out["status"] == 503 and out["type"].startswith("application/problem+json")
    assert "queue" in out["body"]["detail"]
    assert out["job_status"] == "queued"  # stored, to be sent by the recovery sweep
