"""/docs and /redoc load from the server alone: every script, style sheet and icon they name is local
and served, so the API's documentation works on a clinic network without internet."""

from __future__ import annotations

import re
from html.parser import HTMLParser

import pytest
from fastapi.testclient import TestClient

from services.api import create_app
from services.api.config import ApiSettings


class _Assets(HTMLParser):
    """Every URL a page loads: src of script/img, href of link, ReDoc's spec-url; plus URLs quoted in
    inline scripts."""

    def __init__(self) -> None:
        super().__init__()
        self.urls: list[str] = []
        self._in_script = False

    def handle_starttag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        a = dict(attrs)
        if tag in ("script", "img") and a.get("src"):
            self.urls.append(a["src"])
        if tag == "link" and a.get("href"):
            self.urls.append(a["href"])
        if tag == "redoc" and a.get("spec-url"):
            self.urls.append(a["spec-url"])
        self._in_script = tag == "script"

    def handle_endtag(self, tag: str) -> None:
        self._in_script = False

    def handle_data(self, data: str) -> None:
        if self._in_script:
            self.urls += re.findall(r"""["'](https?://[^"']+|/[^"'\s]+)["']""", data)


@pytest.fixture(scope="module")
def client(tmp_path_factory):
    mp = pytest.MonkeyPatch()
    home = tmp_path_factory.mktemp("home")
    mp.setenv("MOCAPLABEL_HOME", str(home))
    mp.setenv("MOCAPLABEL_INSTALL_DEFAULT_MODEL", "false")
    with TestClient(create_app(ApiSettings(spool_dir=home / "spool"))) as c:
        yield c
    mp.undo()


@pytest.mark.parametrize("page", ["/docs", "/redoc"])
def test_docs_pages_load_only_local_assets(client: TestClient, page: str) -> None:
    r = client.get(page)
    assert r.status_code == 200 and r.headers["content-type"].startswith("text/html")
    parser = _Assets()
    parser.feed(r.text)
    assert parser.urls, "the page names no asset: nothing was checked"
    external = [u for u in parser.urls if re.match(r"^([a-z]+:)?//", u)]
    assert not external, f"{page} loads from other hosts: {external}"
    assert "/openapi.json" in parser.urls  # the spec the page renders, from this server
    for url in parser.urls:
        got = client.get(url)
        assert got.status_code == 200 and got.content, url
    scripts = [u for u in parser.urls if u.endswith(".js")]
    assert scripts and all(len(client.get(u).content) > 100_000 for u in scripts)  # the real bundles


def test_docs_assets_hold_no_remote_fetch_the_page_would_make(client: TestClient) -> None:
    """ReDoc can pull Google Fonts and Swagger UI a validator badge; neither may be asked for."""
    docs, redoc = client.get("/docs").text, client.get("/redoc").text
    assert "fonts.googleapis.com" not in redoc
    assert '"validatorUrl": null' in docs
    assert "cdn.jsdelivr.net" not in docs + redoc


def test_docs_pages_tell_the_browser_to_ask_no_other_host(client: TestClient) -> None:
    """ReDoc's bundle loads its footer logo from cdn.redoc.ly whatever its options say: the bundle served
    here has that address emptied, and both pages carry a policy that keeps the browser on this server."""
    redoc = client.get("/redoc").text
    (bundle,) = [u for u in re.findall(r'src="([^"]+\.js)"', redoc)]
    js = client.get(bundle).content
    assert len(js) > 100_000 and b"cdn.redoc.ly/redoc/logo-mini.svg" not in js
    for page in ("/docs", "/redoc"):
        policy = client.get(page).headers["content-security-policy"]
        assert "default-src 'self'" in policy and "img-src 'self' data:" in policy
