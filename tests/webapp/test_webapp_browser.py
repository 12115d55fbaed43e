"""The web app in real headless Chromium (Debian's, driven by Playwright) against a real API stack.

A clinician's day in one test: sign in with an API key, drop a session of three real walkNorm captures,
watch them labelled, open a review, see the 3D view draw the markers (checked on the screenshot's
pixels), swap two markers' labels over a frame range, mark the trial verified and find the swap in the
downloaded C3D, the same bytes the store keeps as the trial's ground truth, and in the downloaded TRC as
OpenSim reads it. No request may leave the server while the app, /docs and /redoc load. Screenshots are
kept under tests/artifacts/webapp/.
"""

from __future__ import annotations

import base64
import time
from pathlib import Path

import numpy as np
import pytest

from tests.conftest import ROOT
from tests.webapp.conftest import SESSION, SUBJECTS

pytestmark = pytest.mark.services

CHROMIUM = "/usr/bin/chromium"
ARGS = [
    "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
    "--disable-background-networking", "--disable-component-update", "--disable-sync",
]
ARTIFACTS = ROOT / "tests" / "artifacts" / "webapp"
WAIT_MS = 120_000  # the longest any step of the browser test waits for its condition
SWAP = ("LKNE", "RKNE", 40, 119)  # the clinician's correction: these frames had the knees swapped


def browser_context(playwright, user_data: Path):
    """Debian's Chromium, headless, a fresh profile, nothing fetched in the background."""
    if not Path(CHROMIUM).exists():
        pytest.fail(f"{CHROMIUM} is missing: apt-get install chromium (never `playwright install`)")
    return playwright.chromium.launch_persistent_context(
        str(user_data), executable_path=CHROMIUM, args=ARGS, headless=True,
        viewport={"width": 1480, "height": 1000}, accept_downloads=True,
    )


def _drop(page, files: list[Path]) -> None:
    """Drag and drop the files onto the drop zone, as a browser delivers them (a DataTransfer of Files)."""
    payload = [{"name": p.name, "data": base64.b64encode(p.read_bytes()).decode()} for p in files]
    transfer = page.evaluate_handle(
        """(files) => { const dt = new DataTransfer();
             for (const f of files) {
               const bin = atob(f.data); const b = new Uint8Array(bin.length);
               for (let i = 0; i < bin.length; i++) b[i] = bin.charCodeAt(i);
               dt.items.add(new File([b], f.name, {type: "application/octet-stream"})); }
             return dt; }""",
        payload,
    )
    page.dispatch_event("#drop-zone", "dragover", {"dataTransfer": transfer})
    page.dispatch_event("#drop-zone", "drop", {"dataTransfer": transfer})


def marker_pixels(png: bytes, n_markers: int) -> list[int]:
    """Per marker, the pixels of the screenshot in that marker's own colour (the app's
    ``hsl(i * 137.508, 70%, 42%)``): a marker drawn is a dot of about 90 such pixels."""
    import colorsys
    import io

    from PIL import Image

    rgb = np.asarray(Image.open(io.BytesIO(png)).convert("RGB"), dtype=np.int32)
    counts = []
    for i in range(n_markers):
        r, g, b = colorsys.hls_to_rgb((i * 137.508 % 360) / 360, 0.42, 0.70)
        want = np.array([r, g, b]) * 255
        counts.append(int((np.abs(rgb - want).max(axis=2) <= 14).sum()))
    return counts


def markers_visible(png: bytes, n_markers: int = 15) -> int:
    """How many of the markers show as a dot of their colour (>= 30 pixels) on the screenshot."""
    return sum(c >= 30 for c in marker_pixels(png, n_markers))


def test_sign_in_upload_review_correct_verify(stack, session_files, tmp_path):
    from playwright.sync_api import expect, sync_playwright

    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    server = stack.base
    # without three.js the app's module graph never runs and no page ever shows: say so now, not after
    # the sign-in page has stayed hidden for the whole time budget
    three = stack.client.get("/app/vendor/three/three.core.min.js")
    assert three.status_code == 200, three.text
    with sync_playwright() as pw:
        ctx = browser_context(pw, tmp_path / "profile")
        try:
            requests: list[str] = []
            ctx.on("request", lambda r: requests.append(r.url))
            page = ctx.new_page()
            errors: list[str] = []  # uncaught script errors: why a page would never show
            page.on("pageerror", lambda exc: errors.append(str(exc)))
            # 2 shared cores under the load of several test runs: every wait, the page's and the
            # assertions', is for its condition up to 2 min. `expect` does not follow the page's default
            # timeout (its own is 5 s), and the sign-in page only shows once the whole module graph
            # (three.js included) has loaded and run: under load that took longer than 5 s.
            page.set_default_timeout(WAIT_MS)
            expect.set_options(timeout=WAIT_MS)
            page.goto(server + "/app/")
            expect(page.locator("#page-signin"), f"script errors: {errors}").to_be_visible()
            page.fill("#api-key", "not-a-key")
            page.click("#signin-form button[type=submit]")
            expect(page.locator("#signin-error")).to_contain_text("unknown or revoked")
            page.fill("#api-key", stack.key)
            page.click("#signin-form button[type=submit]")
            expect(page.locator("#page-trials")).to_be_visible()
            assert page.evaluate("sessionStorage.getItem('mocaplabel.apiKey')") == stack.key
            page.wait_for_load_state("networkidle")
            # everything the app loaded came from the server itself
            foreign = [u for u in requests if not (u.startswith(server) or u.startswith(("blob:", "data:")))]
            assert not foreign, f"requests to other hosts while the app loaded: {foreign}"
            assert any(u.endswith("/app/vendor/three/three.core.min.js") for u in requests)

            # a whole session, dropped at once, uploaded with a progress bar per file
            _drop(page, session_files)
            expect(page.locator("#upload-list li")).to_have_count(3)
            page.fill("#session-name", "gait lab 2026-12-21")
            page.click("#upload-button")
            rows = page.locator("#upload-list li")
            deadline = time.monotonic() + 300
            while time.monotonic() < deadline:
                states = rows.locator(".state").all_inner_texts()
                if all(s.startswith(("labelled", "labelling failed", "refused")) for s in states):
                    break
                time.sleep(0.5)
            assert all(s.startswith("labelled") for s in states), f"{states}\n{stack.log('worker')}"
            assert rows.locator("progress").evaluate_all("e => e.map(x => x.value)") == [1, 1, 1]
            page.fill("#filter-session", "gait lab 2026-12-21")  # other tests share the stack
            table = page.locator("#trials tbody tr")
            expect(table).to_have_count(3)
            text = page.locator("#trials").inner_text()
            for name, subject in zip(SESSION, SUBJECTS, strict=True):
                assert name in text and subject in text
            assert text.count("gait lab 2026-12-21") == 3
            page.fill("#filter-subject", SUBJECTS[1])
            expect(table).to_have_count(1)
            expect(table.first).to_contain_text(SESSION[1])
            page.screenshot(path=str(ARTIFACTS / "trials.png"), full_page=True)

            # the review page: the 3D view draws the markers
            table.first.click()
            page.wait_for_function("document.body.dataset.reviewReady")
            trial_id = page.evaluate("location.hash").rsplit("/", 1)[-1]
            page.wait_for_function(f"document.body.dataset.timelineReady === '{trial_id}'")
            assert any(u.endswith("/app/vendor/plotly.min.js") for u in requests)
            canvas = page.locator("#view3d")
            assert markers_visible(canvas.screenshot()) >= 12  # a few may hide behind others
            page.screenshot(path=str(ARTIFACTS / "review.png"), full_page=True)
            # rotating the view redraws it from another side (OrbitControls on the canvas)
            before = canvas.screenshot()
            box = canvas.bounding_box()
            page.mouse.move(box["x"] + box["width"] / 2, box["y"] + box["height"] / 2)
            page.mouse.down()
            page.mouse.move(box["x"] + box["width"] / 2 + 180, box["y"] + box["height"] / 2, steps=6)
            page.mouse.up()
            after = canvas.screenshot()
            assert before != after and markers_visible(after) >= 12
            # scrub to a frame and play
            page.locator("#scrub").fill("100")
            expect(page.locator("#frame-label")).to_contain_text("frame 100 /")
            page.click("#play")
            # playing draws frames: wait until it has drawn a few (a fixed 0.6 s drew fewer than 4 at
            # 6 frames/s under load), then pause
            page.wait_for_function("window.mocaplabelPlayback && window.mocaplabelPlayback.frames > 3")
            page.click("#play")
            assert page.evaluate("window.mocaplabelPlayback.frames") > 3

            # the correction: swap the knees over a frame range, then verify
            a, b, first, last = SWAP
            page.check("input[name=op][value=swap]")
            page.select_option("#c-marker", a)
            page.select_option("#c-other", b)
            page.fill("#c-first", str(first))
            page.fill("#c-last", str(last))
            page.click("#c-apply")
            expect(page.locator("#corrections li")).to_have_count(1)
            expect(page.locator("#corrections li").first).to_contain_text(f"frames {first}–{last}")
            page.click("#verify")
            expect(page.locator("#review-status")).to_have_text("verified")
            page.locator("#scrub").fill(str(first + 10))
            page.screenshot(path=str(ARTIFACTS / "review-corrected.png"), full_page=True)
            with page.expect_download() as dl:
                page.click("#dl-c3d")
            corrected = tmp_path / "corrected.c3d"
            dl.value.save_as(corrected)
            assert dl.value.suggested_filename.endswith(".corrected.c3d")
            expect(page.locator("#dl-trc")).to_have_text("Download corrected TRC")
            with page.expect_download() as dl:
                page.click("#dl-trc")
            corrected_trc = tmp_path / "corrected.trc"
            dl.value.save_as(corrected_trc)
            assert dl.value.suggested_filename.endswith(".corrected.trc")
            foreign = [u for u in requests if not (u.startswith(server) or u.startswith(("blob:", "data:")))]
            assert not foreign, f"requests to other hosts: {foreign}"

            # the API's documentation renders, and asks nothing of another host either (fonts, validator)
            for path, drawn in (("/docs", ".swagger-ui .info .title"), ("/redoc", ".menu-content li")):
                page.goto(server + path)
                expect(page.locator(drawn).first).to_be_visible()
                page.wait_for_load_state("networkidle")
                page.screenshot(path=str(ARTIFACTS / f"{path.strip('/')}.png"))
            assert any(u.endswith("/openapi.json") for u in requests)
            foreign = [u for u in requests if not (u.startswith(server) or u.startswith(("blob:", "data:")))]
            assert not foreign, f"requests to other hosts while /docs and /redoc loaded: {foreign}"
        finally:
            expect.set_options(timeout=None)  # back to Playwright's default for any later test
            ctx.close()

    # the swap is in the downloaded C3D, over exactly those frames, and it is the stored ground truth
    from mocaplabel.io import read_c3d

    labelled = tmp_path / "labelled.c3d"
    labelled.write_bytes(stack.client.get(f"/v1/trials/{trial_id}/labelled.c3d").content)
    lab, cor = read_c3d(labelled), read_c3d(corrected)
    la, lb, ca, cb = lab.channel(a), lab.channel(b), cor.channel(a), cor.channel(b)
    inside = slice(first, last + 1)
    np.testing.assert_allclose(ca[inside], lb[inside], atol=0.01, equal_nan=True)
    np.testing.assert_allclose(cb[inside], la[inside], atol=0.01, equal_nan=True)
    for sl in (slice(0, first), slice(last + 1, None)):
        np.testing.assert_allclose(ca[sl], la[sl], atol=0.01, equal_nan=True)
        np.testing.assert_allclose(cb[sl], lb[sl], atol=0.01, equal_nan=True)
    assert np.isfinite(la[inside]).any() and not np.allclose(la[inside], lb[inside], equal_nan=True)
    trial = stack.store.trials.get(trial_id)
    assert trial.verified and trial.corrected
    assert stack.store.trials.ground_truth_bytes(trial_id) == corrected.read_bytes()

    # the TRC the page downloaded opens in OpenSim's reader with the swap, Y up (walkNorm is Z up)
    opensim = pytest.importorskip("opensim")
    table = opensim.TimeSeriesTableVec3(str(corrected_trc))
    assert table.getNumRows() == cor.points.shape[0]

    def trc(name: str) -> np.ndarray:
        col = table.getDependentColumn(name)
        return np.array([[col[t][k] for k in range(3)] for t in range(table.getNumRows())])

    y_up = np.array([[1.0, 0, 0], [0, 0, 1], [0, -1, 0]])
    np.testing.assert_allclose(trc(a)[inside], lb[inside] @ y_up.T, atol=1e-3, equal_nan=True)
    np.testing.assert_allclose(trc(b)[inside], la[inside] @ y_up.T, atol=1e-3, equal_nan=True)
    np.testing.assert_allclose(trc(a)[: first], la[: first] @ y_up.T, atol=1e-3, equal_nan=True)
