"""What the trial list shows about an upload beyond its file name: who was captured and in which session."""

from __future__ import annotations

import re
from pathlib import Path

from mocaplabel.errors import MocapError
from mocaplabel.io import read_trial

_TEXT = re.compile(r"[^\w .,:;()/#+-]")  # what a session name may hold once cleaned for display


def upload_meta(path: Path, fields: dict[str, str]) -> dict[str, str]:
    """What the trial list shows about an upload: the subject from the C3D's SUBJECTS:NAMES and the session
    the client named (a folder dropped in the app). A file the reader refuses gives no subject; the
    labelling job reports why."""
    meta: dict[str, str] = {}
    session = _TEXT.sub("", fields.get("session", "")).strip()[:128]
    if session:
        meta["session"] = session
    try:
        subjects = read_trial(path, timeout=30).meta.get("subjects") or []
    except MocapError:
        subjects = []
    if subjects:
        meta["subject"] = ", ".join(str(s) for s in subjects)[:128]
    return meta
