"""What the trial list shows about an upload beyond its file name: who was captured and in which session."""

from __future__ import annotations

import re
from pathlib import Path

from mocaplabel.errors import MocapError
from mocaplabel.io import read_trial
from mocaplabel.trial import Trial

_TEXT = re.compile(r"[^\w .,:;()/#+-]")  # what a session name may hold once cleaned for display


def read_upload(path: Path) -> Trial | None:
    """The upload as a trial, None when the reader refuses it (the labelling job then reports why)."""
    try:
        return read_trial(path, timeout=30)
    except MocapError:
        return None


def upload_meta(trial: Trial | None, fields: dict[str, str]) -> dict[str, str]:
    """What the trial list shows about an upload: the subject from the C3D's SUBJECTS:NAMES and the session
    the client named (a folder dropped in the app). A file the reader refused gives no subject."""
    meta: dict[str, str] = {}
    session = _TEXT.sub("", fields.get("session", "")).strip()[:128]
    if session:
        meta["session"] = session
    subjects = (trial.meta.get("subjects") or []) if trial is not None else []
    if subjects:
        meta["subject"] = ", ".join(str(s) for s in subjects)[:128]
    return meta
