"""A client of the REST API, as a clinic's script would be: upload, poll, download, summarise.

``mocaplabel serve --demo`` runs it against the server it just started; the benchmark reuses
``label_trial``.
"""

from __future__ import annotations

import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import httpx

SAMPLES = Path(__file__).resolve().parent / "samples"
DEFAULT_SAMPLE = SAMPLES / "gait-sample.c3d"


def label_trial(
    client: httpx.Client, path: Path, motion: str = "gait", timeout: float = 300.0, poll: float = 0.02
) -> tuple[dict, bytes]:
    """Upload ``path``, wait for its job, return (final job, labelled C3D bytes). Raises RuntimeError with
    the server's problem detail when anything is refused or the job fails."""
    with path.open("rb") as fh:
        r = client.post(
            "/v1/trials", files={"file": (path.name, fh, "application/octet-stream")}, data={"motion": motion}
        )
    if r.status_code != 202:
        raise RuntimeError(f"upload refused ({r.status_code}): {r.text}")
    location = r.headers["Location"]
    deadline = time.monotonic() + timeout
    while True:
        job = client.get(location).json()
        if job["status"] in ("succeeded", "failed"):
            break
        if time.monotonic() > deadline:
            raise RuntimeError(f"job {job['id']} still {job['status']} after {timeout:.0f} s")
        time.sleep(poll)
    if job["status"] == "failed":
        raise RuntimeError(f"labelling failed: {job.get('error')}")
    r = client.get(job["links"]["labelled_c3d"])
    r.raise_for_status()
    return job, r.content


def run_demo(
    base: str,
    key: str,
    sample: Path | None = None,
    echo: Callable[[str], None] = print,
    out_dir: Path | None = None,
    link_report: bool = True,
) -> dict:
    """Label ``sample`` (default: the bundled gait trial) on the server at ``base``; print what a user
    needs to see; return the JSON report. The labelled C3D goes to ``out_dir`` (default: a new temporary
    folder, never the current one, which may be a checkout). ``link_report``: print the report's URL (the
    server stays up); else save the report page beside the C3D, since the URL dies with the server."""
    sample = sample or DEFAULT_SAMPLE
    out_dir = out_dir or Path(tempfile.mkdtemp(prefix="mocaplabel-demo-"))
    with httpx.Client(base_url=base, headers={"Authorization": f"Bearer {key}"}, timeout=60) as client:
        echo(f"demo: uploading {sample.name} to {base}/v1/trials …")
        t0 = time.perf_counter()
        job, labelled = label_trial(client, sample)
        elapsed = time.perf_counter() - t0
        out = out_dir / f"{sample.stem}.labelled.c3d"
        out.write_bytes(labelled)
        report = client.get(job["links"]["report"]).json()
        page = None
        if not link_report:
            page = out_dir / f"{sample.stem}.report.html"
            page.write_text(client.get(job["links"]["report_html"]).text, encoding="utf-8")
    ov = report["overall"]
    echo(f"demo: labelled in {elapsed:.2f} s by model {report.get('motion')} v{report.get('model_version')}")
    echo(
        f"demo: {report['n_frames']} frames at {report['rate']:g} Hz, {len(report['markers'])} markers, "
        f"coverage {100 * ov['coverage']:.1f}%, mean confidence "
        f"{ov['mean_confidence'] if ov['mean_confidence'] is None else round(ov['mean_confidence'], 3)}"
    )
    worst = [m for m in sorted(report["markers"], key=lambda m: m["coverage"]) if m["coverage"] < 1.0][:3]
    shown = ", ".join(f"{m['marker']} {100 * m['coverage']:.0f}%" for m in worst)
    echo(f"demo: least covered markers: {shown}" if worst else "demo: every marker labelled in every frame")
    echo(f"demo: labelled C3D written to {out}")
    if page is None:
        # every read needs a key: the browser signs in to the web app with the demo's clinic key
        echo(f"demo: review it in the web app: {base}/app/#/trial/{job['result']['trial_id']} "
             f"(sign in with the demo key {key})")
        echo(f"demo: report: {base}{job['links']['report_html']} (send the key: Authorization: Bearer …)")
    else:
        echo(f"demo: report saved to {page}")
    return report
