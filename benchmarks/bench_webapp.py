"""The web app's review page in real headless Chromium: how fast it opens and how smoothly it plays.

    python benchmarks/bench_webapp.py              # embedded stack (SQLite), Debian's /usr/bin/chromium

A 600-frame full-body trial (walkNorm_NP1005a05: every marker of its Plug-in Gait full-body set, 150 Hz,
cut to 600 frames, three ghost channels added) is stored as labelled, with a per-marker confidence,
then its review page (``/app/#/trial/ID``) is opened in fresh tabs:

- open: from navigation start to the 3D view drawn with the first frame (the page's own
  ``performance.now()`` when it sets ``data-review-ready``): page, script, three.js, the trial's frames as
  one base64 float32 array, decode, first draw. The first tab is cold (nothing cached), the others warm;
- play: the page plays the trial for 5 s; frames drawn per second counted by the page's
  requestAnimationFrame loop (each draws one trial frame in place) and by the 3D view's draw counter,
  with the time one draw takes; then, as a control, the requestAnimationFrame rate of an empty tab
  (the ceiling this machine gives any page at that moment).

Chromium runs as in the tests: --headless --no-sandbox --disable-gpu (software everything), a fresh
profile. The machine is the project's 2-core box, shared with other jobs: the load average is printed.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from tests.support.api_stack import ApiStack  # noqa: E402
from tests.webapp.test_webapp_browser import browser_context  # noqa: E402

TRIAL = ROOT.parent / "shared" / "data" / "gait-walknorm" / "walkNorm_NP1005a05.c3d"
N_FRAMES = 600
ARTIFACTS = ROOT / "tests" / "artifacts" / "webapp"


def full_body_labelled(tmp: Path) -> tuple[bytes, dict]:
    """(labelled C3D bytes, report) of the full-body trial: its own markers as the labels."""
    from mocaplabel.io import read_trial, write_labelled_c3d

    trial = read_trial(TRIAL)
    names = [n for n in trial.labels if not n.startswith("*")]
    pts = trial.points[:N_FRAMES, [trial.labels.index(n) for n in names]]
    rng = np.random.default_rng(0)
    centre = np.nanmean(pts, axis=1, keepdims=True)
    ghosts = centre + rng.normal(0, 250, size=(N_FRAMES, 3, 3))
    ghosts[rng.random((N_FRAMES, 3)) < 0.6] = np.nan
    out = write_labelled_c3d(tmp / "full-body.c3d", marker_names=names, labelled=pts, extra=ghosts,
                             rate=trial.rate, vertical_axis=trial.vertical_axis)
    seen = np.isfinite(pts).all(axis=2)
    confidence = np.where(seen, np.clip(rng.normal(0.9, 0.12, seen.shape), 0, 1), 0.0)
    assignment = np.where(seen, np.arange(len(names))[None, :], -1)
    report = {"markers": names, "rate": trial.rate, "n_frames": N_FRAMES,
              "assignment": assignment.tolist(), "confidence": np.round(confidence, 4).tolist()}
    return out.read_bytes(), report


_STEPS = (
    ("without the timeline", "document.getElementById('timeline').style.display = 'none'"),
    ("and without slider and frame number",
     "for (const id of ['scrub', 'frame-label']) document.getElementById(id).style.display = 'none'"),
    ("and a half-height 3D view",
     "document.getElementById('view3d').style.height = '280px'; mocaplabelView.resize()"),
    ("and no drawing at all", "mocaplabelView.render = () => {}"),
)


def decompose(page, seconds: float) -> None:
    """Play again after each step of ``_STEPS`` (they accumulate) and print the frames/s."""
    for label, script in _STEPS:
        page.evaluate(script)
        page.click("#play")
        page.wait_for_timeout(seconds * 1000)
        frames, elapsed = page.evaluate("[mocaplabelPlayback.frames, mocaplabelPlayback.elapsed]")
        page.click("#play")
        print(f"  play {label}: {frames / elapsed * 1000:.1f} frames/s")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--tabs", type=int, default=5, help="review pages opened (the first is cold)")
    ap.add_argument("--play-seconds", type=float, default=5.0)
    ap.add_argument("--decompose", action="store_true",
                    help="then play again without the timeline, without the slider and frame number, with a "
                    "half-height 3D view and without drawing, to show where a frame's time goes")
    args = ap.parse_args()
    from playwright.sync_api import sync_playwright

    with tempfile.TemporaryDirectory() as tmp_name, ApiStack(Path(tmp_name), embedded=True) as stack:
        tmp = Path(tmp_name)
        data, report = full_body_labelled(tmp)
        # stored for the clinic of the stack's key where keys are clinic-scoped
        clinic = getattr(stack, "CLINIC", None)
        t = stack.store.trials.create("gait", "NP1005a05-full-body.c3d", data,
                                      **({"clinic": clinic} if clinic else {}))
        stack.store.trials.set_labelled(t.id, data, report, None)
        size = len(stack.client.get(f"/v1/trials/{t.id}/review").content)
        opens, fps_loop, fps_drawn, phases = [], [], [], []
        with sync_playwright() as pw:
            ctx = browser_context(pw, tmp / "profile")
            ctx.add_init_script(f"sessionStorage.setItem('mocaplabel.apiKey', {json.dumps(stack.key)})")
            try:
                for i in range(args.tabs):
                    page = ctx.new_page()
                    page.set_default_timeout(120_000)
                    page.goto(f"{stack.base}/app/#/trial/{t.id}")
                    page.wait_for_function("document.body.dataset.reviewReadyMs")
                    opens.append(float(page.evaluate("document.body.dataset.reviewReadyMs")))
                    phases.append(page.evaluate("mocaplabelTimings"))
                    if i == args.tabs - 1:
                        page.wait_for_function("document.body.dataset.timelineReady")
                        drawn0, ms0 = page.evaluate(
                            "[mocaplabelView.stats.rendered, mocaplabelView.stats.drawMs]"
                        )
                        page.click("#play")
                        page.wait_for_timeout(args.play_seconds * 1000)
                        stats = page.evaluate(
                            "[mocaplabelPlayback.frames, mocaplabelPlayback.elapsed,"
                            " mocaplabelView.stats.rendered, mocaplabelView.stats.drawMs]"
                        )
                        page.click("#play")
                        fps_loop.append(stats[0] / stats[1] * 1000)
                        fps_drawn.append((stats[2] - drawn0) / stats[1] * 1000)
                        draw_ms = (stats[3] - ms0) / max(1, stats[2] - drawn0)
                        ARTIFACTS.mkdir(parents=True, exist_ok=True)
                        page.screenshot(path=str(ARTIFACTS / "bench-review.png"))
                        if args.decompose:
                            decompose(page, args.play_seconds)
                    page.close()
                # control: how many requestAnimationFrame callbacks an empty tab gets on this machine now
                blank = ctx.new_page()
                blank_fps = blank.evaluate(
                    """(ms) => new Promise((done) => { let n = 0; const t0 = performance.now();
                         const f = (t) => { n++; if (t - t0 < ms) requestAnimationFrame(f);
                                            else done(n / (t - t0) * 1000); };
                         requestAnimationFrame(f); })""",
                    args.play_seconds * 1000,
                )
                blank.close()
            finally:
                ctx.close()
        print(f"machine: {platform.node()} {os.cpu_count()} cores, load average {os.getloadavg()}")
        print(f"trial: {TRIAL.name} cut to {N_FRAMES} frames, {len(report['markers'])} markers + 3 ghost "
              f"channels; review document {size / 1e6:.2f} MB")
        print(f"open (ms, navigation start -> 3D view drawn): cold {opens[0]:.0f}, warm "
              f"{', '.join(f'{x:.0f}' for x in opens[1:])} (median {np.median(opens[1:]):.0f})")
        for name, a, b in (("module graph (page, app.js, three.js)", None, "appStart"),
                           ("review request (server + transfer)", "fetchStart", "fetched"),
                           ("decode (base64 -> Float32Array)", "fetched", "decoded")):
            vals = [p[b] - (p[a] if a else 0) for p in phases[1:]]
            print(f"  warm {name}: median {np.median(vals):.0f} ms")
        print(f"play: {fps_loop[0]:.1f} frames/s (rAF loop), {fps_drawn[0]:.1f} draws/s of the 3D view; "
              f"one draw takes {draw_ms:.2f} ms of the page's time ({1000 / draw_ms:.0f} draws/s of budget)")
        print(f"control: an empty tab gets {blank_fps:.1f} requestAnimationFrame callbacks/s right now")


if __name__ == "__main__":
    main()
