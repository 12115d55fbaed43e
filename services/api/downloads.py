"""How every download names its file: after the client's upload (``<stem>.labelled.c3d``, …), in a
``Content-Disposition`` any client parses. Starlette encodes headers as latin-1 and a file name comes from
the client, so the header carries an ASCII ``filename`` (for old clients) and the exact UTF-8 name as RFC
5987 ``filename*``: "Łódź – gång.c3d" or a ``"`` in a name can neither fail the response nor break it."""

from __future__ import annotations

import re
import unicodedata
from pathlib import PurePosixPath
from urllib.parse import quote

_UNSAFE_ASCII = re.compile(r"[^A-Za-z0-9._ ()+,=@&!#{}\[\]~-]")


def download_name(original_name: str | None, trial_id: str, what: str) -> str:
    """``<upload stem>.<what>`` (``what``: "labelled.c3d", "corrected.trc", …); the trial id as the stem
    when the upload had no name."""
    stem = PurePosixPath((original_name or "").replace("\\", "/")).stem.strip() or trial_id
    return f"{stem}.{what}"


def content_disposition(name: str) -> str:
    """``attachment`` with an ASCII fallback ``filename`` and the UTF-8 name as ``filename*``."""
    folded = "".join(c for c in unicodedata.normalize("NFKD", name) if not unicodedata.combining(c))
    fallback = _UNSAFE_ASCII.sub("_", folded).strip() or "download"
    return f"attachment; filename=\"{fallback}\"; filename*=UTF-8''{quote(name, safe='')}"
