"""What a browser makes of a download's ``Content-Disposition``."""

from __future__ import annotations

import re
from urllib.parse import unquote


def saved_as(header: str) -> str:
    """The name a browser saves an attachment under (RFC 6266 §4.3: ``filename*`` over ``filename``),
    checking the header is ASCII (latin-1 encoding on the server cannot fail) and well formed."""
    header.encode("ascii")
    kind, *params = [p.strip() for p in re.split(r';(?=(?:[^"]*"[^"]*")*[^"]*$)', header)]
    assert kind == "attachment", header
    values = dict(p.split("=", 1) for p in params)
    assert set(values) == {"filename", "filename*"}, header
    fallback = values["filename"]
    assert re.fullmatch(r'"[\x20-\x7e]*"', fallback) and '"' not in fallback[1:-1], header
    charset, _lang, encoded = values["filename*"].split("'", 2)
    assert charset == "UTF-8" and re.fullmatch(r"[A-Za-z0-9%!#$&+.^_`|~-]+", encoded), header
    return unquote(encoded, errors="strict")
