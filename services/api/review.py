"""What the web app's trial list and review page need: trials with their C3D metadata, a labelled trial's
frames as one compact array, and the clinician's corrections stored as the trial's ground truth.

The review data is built from the stored labelled C3D (read through the memory-capped reader) with the
stored corrections replayed on it (``corrections``); a labelled C3D never changes, so its parse is kept
for the last few trials opened. Corrections write a corrected C3D (same source, analogs and events as the
labelled one) that ``verify`` keeps and that retraining reads as the trial's ground truth.

A clinic may also verify with a corrected C3D of its own (edited in Nexus, Mokka…). That file is then the
trial: the review shows it, the corrected downloads are it, retraining reads it. The corrections made
before it stay in the report's list, with the file recorded after them (``corrected_files``), so the
history a reviewer sees is complete; further corrections in the browser are refused, because replaying
them on the labeller's output would silently drop what the file changed.
"""

from __future__ import annotations

import base64
import hashlib
import json
import re
import tempfile
import threading
from collections import OrderedDict
from pathlib import Path
from typing import Any

import numpy as np
import sqlalchemy as sa

from mocaplabel.errors import TrialFormatError
from models_store import db as store_db
from models_store.audit import Principal
from models_store.schema import jobs, trials

from .backend import Backend, labels_from_stored
from .corrections import Correction, CorrectionError, LabelledState, replay
from .downloads import download_name
from .problems import ApiProblem
from .report import LOW_CONFIDENCE

_MAX_PARSED = 8  # labelled trials whose parsed frames are kept per API process

# Sticks drawn between markers when both are in the trial (Plug-in Gait / Helen Hayes names): pelvis,
# legs, feet, trunk, head and arms, as a clinician sees them in Nexus or QTM.
SEGMENTS: tuple[tuple[str, str], ...] = (
    ("LASI", "RASI"), ("LASI", "SACR"), ("RASI", "SACR"), ("LASI", "LPSI"), ("RASI", "RPSI"),
    ("LPSI", "RPSI"), ("LASI", "LTHI"), ("LTHI", "LKNE"), ("LKNE", "LTIB"), ("LTIB", "LANK"),
    ("LANK", "LHEE"), ("LHEE", "LTOE"), ("LANK", "LTOE"), ("RASI", "RTHI"), ("RTHI", "RKNE"),
    ("RKNE", "RTIB"), ("RTIB", "RANK"), ("RANK", "RHEE"), ("RHEE", "RTOE"), ("RANK", "RTOE"),
    ("LFHD", "RFHD"), ("RFHD", "RBHD"), ("RBHD", "LBHD"), ("LBHD", "LFHD"), ("C7", "T10"), ("C7", "CLAV"),
    ("CLAV", "STRN"), ("C7", "LSHO"), ("C7", "RSHO"), ("CLAV", "LSHO"), ("CLAV", "RSHO"), ("LSHO", "LELB"),
    ("LELB", "LWRA"), ("LELB", "LWRB"), ("LWRA", "LWRB"), ("LWRA", "LFIN"), ("RSHO", "RELB"),
    ("RELB", "RWRA"), ("RELB", "RWRB"), ("RWRA", "RWRB"), ("RWRA", "RFIN"), ("T10", "SACR"),
    ("LKNE", "LANK"), ("RKNE", "RANK"),
)


def _b64(a: np.ndarray, dtype: str) -> str:
    return base64.b64encode(np.ascontiguousarray(a, dtype=dtype).tobytes()).decode("ascii")


def _clinic_of(principal: object) -> str | None:
    """The caller's clinic when its key has one (clinic-scoped keys); None: the caller sees every trial."""
    clinic = getattr(principal, "clinic", None) or getattr(principal, "clinic_id", None)
    return None if clinic is None else str(clinic)


class Review:
    """Built once per app next to the Backend; thread-safe."""

    def __init__(self, backend: Backend) -> None:
        self.backend = backend
        self.store = backend.store
        self._parsed: OrderedDict[str, tuple[LabelledState, dict[str, Any]]] = OrderedDict()
        self._lock = threading.Lock()
        self._writing: dict[str, threading.Lock] = {}
        self._documents: OrderedDict[str, tuple[tuple, bytes]] = OrderedDict()

    # -- list -------------------------------------------------------------------------------------
    def list(
        self,
        principal: object,
        *,
        status: str | None = None,
        subject: str | None = None,
        session: str | None = None,
        q: str | None = None,
        motion: str | None = None,
        limit: int = 200,
    ) -> list[dict[str, Any]]:
        """Trials newest first, each with its subject, session, coverage and job state; filters are
        case-insensitive substrings (status: uploaded, labelling, labelled, failed, verified, corrected)."""
        cols = [trials.c[n] for n in ("id", "motion", "original_name", "status", "verified", "corrected",
                                      "created", "verified_at", "model_version", "job_id")]
        query = (
            sa.select(*cols, jobs.c.params, jobs.c.result, jobs.c.status.label("job_status"), jobs.c.progress)
            .select_from(trials.outerjoin(jobs, jobs.c.id == trials.c.job_id))
            .order_by(trials.c.created.desc())
            .limit(5000)
        )
        clinic = _clinic_of(principal)
        if clinic is not None and "clinic" in trials.c:
            query = query.where(trials.c.clinic == clinic)
        if motion:
            query = query.where(trials.c.motion == motion)
        with self.backend.engine.connect() as conn:
            rows = [dict(r._mapping) for r in conn.execute(query)]
        out = []
        for r in rows:
            meta = (r.get("params") or {}).get("meta") or {}
            result = r.get("result") or {}
            state = r["status"]
            if state == "uploaded" and r.get("job_status") in ("queued", "running"):
                state = "labelling"
            item = {
                "id": r["id"],
                "motion": r["motion"],
                "file": r["original_name"],
                "status": state,
                "verified": bool(r["verified"]),
                "corrected": bool(r["corrected"]),
                "uploaded_at": store_db.as_utc(r["created"]).isoformat() if r["created"] else None,
                "verified_at": store_db.as_utc(r["verified_at"]).isoformat() if r["verified_at"] else None,
                "subject": meta.get("subject"),
                "session": meta.get("session"),
                "coverage": result.get("coverage"),
                "n_frames": result.get("n_frames"),
                "model_version": None if r["model_version"] is None else str(r["model_version"]),
                "progress": float(r.get("progress") or 0),
                "job_id": r["job_id"],
            }
            if _keep(item, status, subject, session, q):
                out.append(item)
            if len(out) >= limit:
                break
        return out

    # -- review -----------------------------------------------------------------------------------
    def _base(self, trial_id: str, who: Principal) -> tuple[LabelledState, dict[str, Any], dict]:
        """(labelled state, facts, stored report) of a labelled trial; the parse is cached."""
        trial = self.backend.trial(trial_id, who)
        self.backend.require_labelled(trial)
        stored = trial.get("report") or {}
        with self._lock:
            hit = self._parsed.get(trial_id)
            if hit is not None:
                self._parsed.move_to_end(trial_id)
        if hit is None:
            hit = self._parse(trial_id, stored, who)
            with self._lock:
                self._parsed[trial_id] = hit
                while len(self._parsed) > _MAX_PARSED:
                    self._parsed.popitem(last=False)
        return hit[0], hit[1], stored

    def _parse(self, trial_id: str, stored: dict, who: Principal) -> tuple[LabelledState, dict[str, Any]]:
        labels = labels_from_stored(stored)
        markers = labels["markers"]
        trial = _read_c3d_bytes(self.backend.labelled_c3d(trial_id, who))
        index = {name: i for i, name in enumerate(trial.labels)}
        missing = [m for m in markers if m not in index]
        if missing:
            raise ApiProblem(409, "report-unavailable",
                             f"the labelled C3D lacks the channels {', '.join(missing)} of its report")
        extras = sorted((n for n in trial.labels if re.fullmatch(r"\*\d+", n)), key=lambda n: int(n[1:]))
        pts = trial.points[:, [index[n] for n in markers + extras]]
        t = pts.shape[0]
        confidence = np.asarray(labels["confidence"], dtype=np.float64)
        if confidence.shape != (t, len(markers)):
            raise ApiProblem(409, "report-unavailable",
                             f"the report has {confidence.shape[0]} frames, the labelled C3D {t}")
        confidence = np.where(np.isfinite(pts[:, : len(markers)]).all(axis=2), confidence, 0.0)
        state = LabelledState(markers, pts, confidence, np.zeros((t, len(markers)), dtype=bool))
        facts = {
            "rate": float(trial.rate),
            "vertical_axis": int(trial.vertical_axis),
            "first_frame": trial.meta.get("first_frame"),
            "subjects": trial.meta.get("subjects") or [],
        }
        return state, facts

    def current(self, trial_id: str, who: Principal,
                ) -> tuple[LabelledState, dict[str, Any], dict, list[Correction]]:
        """(the trial as it stands, facts, stored report, corrections made in the browser): the labelled
        trial with the corrections replayed, or the clinic's own corrected C3D once one was verified."""
        base, facts, stored = self._base(trial_id, who)
        history = [Correction.from_dict(c) for c in stored.get("corrections") or []]
        files = stored.get("corrected_files") or []
        if not files:
            return replay(base, history), facts, stored, history
        return self._uploaded(trial_id, base, files[-1]["sha256"]), facts, stored, history

    def _uploaded(self, trial_id: str, base: LabelledState, sha256: str) -> LabelledState:
        """The clinic's verified corrected C3D as a state; the parse is kept like the labelled one's."""
        key = f"{trial_id}:{sha256}"
        with self._lock:
            hit = self._parsed.get(key)
        if hit is not None:
            return hit[0]
        data = self.store.trials.corrected_bytes(trial_id)
        if data is None or hashlib.sha256(data).hexdigest() != sha256:
            raise ApiProblem(409, "corrected-c3d-changed",
                             f"trial {trial_id}'s corrected C3D is not the file its report records")
        state = _state_from_file(base, _read_c3d_bytes(data))
        with self._lock:
            self._parsed[key] = (state, {})
            while len(self._parsed) > _MAX_PARSED:
                self._parsed.popitem(last=False)
        return state

    def review_json(self, trial_id: str, request: Any, who: Principal) -> bytes:
        """``review`` as JSON bytes, kept per trial until its corrections or verification change: a trial
        reopened (or a second reviewer) costs no parse and no replay."""
        trial = self.backend.trial(trial_id, who)
        stored = trial.get("report") or {}
        key = (len(stored.get("corrections") or []), len(stored.get("corrected_files") or []),
               bool(trial.get("verified")), bool(trial.get("corrected")))
        with self._lock:
            hit = self._documents.get(trial_id)
        if hit is not None and hit[0] == key:
            return hit[1]
        data = json.dumps(self.review(trial_id, request, who), separators=(",", ":")).encode()
        with self._lock:
            self._documents[trial_id] = (key, data)
            while len(self._documents) > _MAX_PARSED:
                self._documents.popitem(last=False)
        return data

    def review(self, trial_id: str, request: Any, who: Principal) -> dict[str, Any]:
        """Everything the review page draws, in one document; frames as base64 little-endian arrays."""
        state, facts, stored, history = self.current(trial_id, who)
        trial = self.backend.trial(trial_id, who)
        markers = state.markers
        n = len(markers)
        labelled = state.labelled()
        t = state.n_frames
        # extras: a point no marker took in that frame (a ghost, or a marker the labeller left out)
        extra_seen = np.isfinite(state.points[:, n:]).all(axis=2)
        index = {m: i for i, m in enumerate(markers)}
        segments = [[index[a], index[b]] for a, b in SEGMENTS if a in index and b in index]
        conf = np.where(labelled, state.confidence, np.nan)
        per_marker = []
        for j, name in enumerate(markers):
            seen = labelled[:, j]
            c = state.confidence[seen, j]
            per_marker.append({
                "marker": name,
                "coverage": float(seen.mean()) if t else 0.0,
                "mean_confidence": float(c.mean()) if c.size else None,
                "low_confidence_frames": int((c < LOW_CONFIDENCE).sum()),
                "corrected_frames": int(state.manual[:, j].sum()),
            })
        out = {
            "trial": self.backend.trial_out(trial, request).model_dump(mode="json"),
            "file": trial.get("original_name"),
            "subject": ", ".join(facts["subjects"]) or None,
            "markers": markers,
            "n_frames": t,
            "n_channels": int(state.points.shape[1]),
            "rate": facts["rate"],
            "first_frame": facts["first_frame"],
            "vertical_axis": facts["vertical_axis"],
            "low_confidence": LOW_CONFIDENCE,
            "segments": segments,
            # (T, n + k, 3) float32 mm, NaN where a channel has no point; markers first, then *0 …
            "points": _b64(state.points, "<f4"),
            "confidence": _b64(conf, "<f4"),  # (T, n), NaN where unlabelled
            "manual": _b64(state.manual, "u1"),  # (T, n), 1 where a clinician decided
            "per_marker": per_marker,
            "overall": {
                "coverage": float(labelled.mean()) if labelled.size else 0.0,
                "unlabelled_points": int(extra_seen.sum()),
                "frames_fully_labelled": int(labelled.all(axis=1).sum()),
            },
            "timeline": {"coverage": labelled.mean(axis=1).round(4).tolist() if t else []},
            "corrections": [c.to_dict() for c in history],
            # corrected C3D files the clinic verified with, each after the first ``after`` corrections
            "corrected_files": stored.get("corrected_files") or [],
            "explanation": _explanation(stored),
            "links": {
                "labelled_c3d": f"/v1/trials/{trial_id}/labelled.c3d",
                "labelled_trc": f"/v1/trials/{trial_id}/labelled.trc",
                "report": f"/v1/trials/{trial_id}/report",
                "report_html": f"/v1/trials/{trial_id}/report.html",
            },
        }
        if trial.get("corrected"):
            out["links"]["corrected_c3d"] = f"/v1/trials/{trial_id}/corrected.c3d"
            out["links"]["corrected_trc"] = f"/v1/trials/{trial_id}/corrected.trc"
        return out

    # -- corrections ------------------------------------------------------------------------------
    def correct(self, trial_id: str, new: list[dict], base: int | None, who: Principal, *, undo: bool = False,
                verify: bool = False) -> dict[str, Any]:
        """Append ``new`` (or drop the last one, ``undo``) to the trial's corrections, write the corrected
        C3D, and optionally mark the trial verified with it. ``base``: how many corrections the client saw;
        409 when another correction landed since, so two reviewers never overwrite each other."""
        with self._lock:
            lock = self._writing.setdefault(trial_id, threading.Lock())
        with lock:
            base_state, facts, stored = self._base(trial_id, who)
            history = [Correction.from_dict(c) for c in stored.get("corrections") or []]
            files = stored.get("corrected_files") or []
            if files and (new or undo):
                raise ApiProblem(
                    409, "trial-corrected-by-file",
                    f"trial {trial_id} was verified with the corrected C3D {files[-1]['file']!r}, which is "
                    "now its labels; correct that file and verify again with it (POST /verify, multipart)")
            if files:  # verify again: the clinic's file stays the trial; nothing is replayed over it
                if verify:
                    self.backend.verify(trial_id, None, who)
                return {"corrections": len(history),
                        "verified": bool(self.backend.trial(trial_id, who).get("verified"))}
            if base is not None and base != len(history):
                raise ApiProblem(409, "corrections-changed",
                                 f"the trial has {len(history)} corrections, not {base}: reload the review")
            try:
                added = [Correction.from_dict(c) for c in new]
            except (KeyError, TypeError, ValueError, IndexError) as exc:
                raise ApiProblem(422, "correction-invalid", f"a correction is malformed ({exc})") from None
            if undo:
                if not history:
                    raise ApiProblem(409, "no-corrections", "the trial has no correction to undo")
                history = history[:-1]
            history = history + added
            try:
                state = replay(base_state, history)
            except CorrectionError as exc:
                raise ApiProblem(422, "correction-invalid", str(exc)) from None
            corrected = self._write(trial_id, state, facts, who) if history else None
            report = {**stored, "corrections": [c.to_dict() for c in history]}
            if verify and corrected is not None:  # the file, its report and the flag in one transaction
                self.backend.verify(trial_id, corrected, who, report=report, expect_status="labelled")
            else:
                self.store.trials.set_corrected(trial_id, corrected, report)
                if verify:  # the trial's own clinic only, audit-logged: the backend's one verify
                    self.backend.verify(trial_id, corrected, who)
        verified = bool(self.backend.trial(trial_id, who).get("verified"))
        return {"corrections": len(history), "verified": verified}

    def _write(self, trial_id: str, state: LabelledState, facts: dict[str, Any], who: Principal) -> bytes:
        """The corrected trial as C3D, written exactly as the labeller writes its output: from the uploaded
        file as source, so analogs, force plates, events and parameters are the input's."""
        from mocaplabel.io import write_labelled_c3d

        trial = self.backend.trial(trial_id, who)
        suffix = Path(trial.get("original_name") or "").suffix.lower()
        suffix = suffix if suffix in (".c3d", ".trc") else ".c3d"
        n = len(state.markers)
        with tempfile.TemporaryDirectory(prefix="mocaplabel-correct-") as tmp:
            src, out = Path(tmp) / f"input{suffix}", Path(tmp) / "corrected.c3d"
            src.write_bytes(self.store.trials.input_bytes(trial_id))
            # the confidence goes into the residuals as in the labeller's output (a corrected sample: 1),
            # so Nexus and Mokka show it and never read a residual of 0 as an interpolated point
            write_labelled_c3d(out, marker_names=state.markers, labelled=state.points[:, :n],
                               extra=state.points[:, n:], rate=facts["rate"], source=src,
                               vertical_axis=facts["vertical_axis"], confidence=state.confidence)
            return out.read_bytes()

    def verify_file(self, trial_id: str, data: bytes, name: str, who: Principal) -> None:
        """Verify the trial with the clinic's own corrected C3D. It must be this trial: readable, the
        trial's frame count, every model marker a channel (422 otherwise), checked against the labelled
        trial or, when the labeller failed or never ran, against the uploaded input and the model its job
        was given. 409 while the label job is queued or running: its output would overwrite the file's
        record. The browser corrections made before it stay listed; the file is recorded after them, in
        the same transaction that stores it."""
        with self._lock:
            lock = self._writing.setdefault(trial_id, threading.Lock())
        with lock:
            trial = self.backend.trial(trial_id, who)
            self.backend.require_clinic(trial, who)
            if self.backend.label_job_busy(trial):
                raise ApiProblem(409, "trial-labelling",
                                 f"trial {trial_id} is being labelled (job {trial.get('job_id')}): verify it "
                                 f"with the file once /v1/jobs/{trial.get('job_id')} has finished")
            try:
                got = _read_c3d_bytes(data)
            except TrialFormatError as exc:
                raise ApiProblem(422, "corrected-c3d-invalid",
                                 f"the corrected C3D cannot be read: {str(exc).split(': ', 1)[-1]}") from None
            stored = trial.get("report") or {}
            if trial["status"] == "labelled" and stored:
                base_state, _facts, stored = self._base(trial_id, who)
                n_frames, markers = base_state.n_frames, list(base_state.markers)
            else:
                n_frames, markers = self._expected(trial)
            if got.points.shape[0] != n_frames:
                raise ApiProblem(422, "corrected-c3d-mismatch",
                                 f"the corrected C3D has {got.points.shape[0]} frames, trial {trial_id} "
                                 f"{n_frames}: send the corrected file of this trial")
            missing = [m for m in markers if m not in got.labels]
            if missing:
                shown = ", ".join(missing[:8]) + (" …" if len(missing) > 8 else "")
                raise ApiProblem(422, "corrected-c3d-mismatch",
                                 f"the corrected C3D has no channel for the markers {shown} of the model; "
                                 "name its channels as the labelled C3D does")
            sha = hashlib.sha256(data).hexdigest()
            history = stored.get("corrections") or []
            entry = {"file": name, "sha256": sha, "after": len(history), "at": store_db.utcnow().isoformat()}
            report = {**stored, "corrected_files": [*(stored.get("corrected_files") or []), entry]}
            # one transaction: the file, the verified flag and the report recording the file
            self.backend.verify(trial_id, data, who, {"file": name, "sha256": sha,
                                                     "corrections_before": len(history)},
                                report=report, expect_status=trial["status"])

    def _expected(self, trial: dict) -> tuple[int, list[str]]:
        """(frames, model markers) a corrected C3D of a trial the labeller gave no output for must have:
        the uploaded input's frame count and the markers of the model version its job was given."""
        from mocaplabel.io import read_trial

        suffix = Path(trial.get("original_name") or "").suffix.lower()
        suffix = suffix if suffix in (".c3d", ".trc") else ".c3d"
        with tempfile.TemporaryDirectory(prefix="mocaplabel-verify-") as tmp:
            src = Path(tmp) / f"input{suffix}"
            src.write_bytes(self.store.trials.input_bytes(trial["id"]))
            try:
                n_frames = int(read_trial(src).points.shape[0])
            except TrialFormatError as exc:
                raise ApiProblem(409, "trial-input-unreadable",
                                 f"trial {trial['id']}'s input cannot be read ({exc}), so no corrected C3D "
                                 "can be checked against it") from None
        version = trial.get("model_version")
        if version is None:
            raise ApiProblem(409, "trial-model-unknown",
                             f"trial {trial['id']} records no model version to check the file's markers")
        _mv, model = self.store.models.load(trial["motion"], int(version))
        return n_frames, list(model.marker_model.markers)

    def trc(self, trial_id: str, who: Principal, *, corrected: bool) -> tuple[bytes, str]:
        """(TRC text, file name) of the labelled trial or, ``corrected``, of the trial as the corrected C3D
        holds it (409 when it has none): the same state the C3D was written from, the model's markers only."""
        from mocaplabel.io import write_labelled_trc

        trial = self.backend.trial(trial_id, who)
        self.backend.require_labelled(trial)
        if corrected and not trial.get("corrected"):
            raise ApiProblem(409, "trial-not-corrected",
                             f"trial {trial_id} has no corrections; its labelled TRC is labelled.trc")
        if corrected:
            state, facts, _stored, _history = self.current(trial_id, who)
        else:
            state, facts, _stored = self._base(trial_id, who)
        n = len(state.markers)
        what = f"{'corrected' if corrected else 'labelled'}.trc"
        name = download_name(trial.get("original_name"), trial_id, what)
        # the TRC's header names its file; a name past the file system's 255 bytes names it by the id
        on_disk = name if len(name.encode()) <= 240 else download_name(None, trial_id, what)
        with tempfile.TemporaryDirectory(prefix="mocaplabel-trc-") as tmp:
            out = write_labelled_trc(Path(tmp) / on_disk, marker_names=state.markers,
                                     labelled=state.points[:, :n], rate=facts["rate"],
                                     vertical_axis=facts["vertical_axis"])
            data = out.read_bytes()
        self.store.audit.record(who, "trial.download", trial_id, {"what": what})
        return data, name

    def corrected_c3d(self, trial_id: str, who: Principal) -> tuple[bytes, str]:
        """(the corrected C3D, its download name)."""
        trial = self.backend.trial(trial_id, who)
        data = self.store.trials.corrected_bytes(trial_id)
        if data is None:
            raise ApiProblem(409, "trial-not-corrected",
                             f"trial {trial_id} has no corrections; its labelled C3D is labelled.c3d")
        return data, download_name(trial.get("original_name"), trial_id, "corrected.c3d")


def _keep(item: dict, status: str | None, subject: str | None, session: str | None, q: str | None) -> bool:
    def has(value: object, needle: str | None) -> bool:
        return not needle or needle.lower() in str(value or "").lower()

    if status:
        flags = {"verified": item["verified"], "corrected": item["corrected"],
                 "unverified": item["status"] == "labelled" and not item["verified"]}
        if not (flags.get(status, False) or item["status"] == status):
            return False
    text = " ".join(str(item.get(k) or "") for k in ("file", "subject", "session", "motion"))
    return has(item["subject"], subject) and has(item["session"], session) and has(text, q)


def _explanation(stored: dict) -> Any:
    """Why coverage is low, when the labeller's report says so (its key has had a few names)."""
    for key in ("low_coverage", "coverage_explanation", "why_low", "explanation"):
        if stored.get(key):
            return stored[key]
    return None


def _read_c3d_bytes(data: bytes):
    """A stored C3D read through the memory-capped reader (it reads files only)."""
    from mocaplabel.io import read_c3d

    with tempfile.TemporaryDirectory(prefix="mocaplabel-review-") as tmp:
        path = Path(tmp) / "trial.c3d"
        path.write_bytes(data)
        return read_c3d(path)


def _state_from_file(base: LabelledState, got: Any) -> LabelledState:
    """A clinic's corrected C3D as a state over ``base``'s markers: a sample that differs from the labelled
    one (moved, added or removed) was decided by a person (manual; confidence 1, or 0 when removed); the
    others keep the labeller's confidence. Every other channel of the file is an unlabelled one."""
    index = {name: i for i, name in enumerate(got.labels)}
    n = len(base.markers)
    markers = got.points[:, [index[m] for m in base.markers]]
    others = [i for i, name in enumerate(got.labels) if name not in set(base.markers)]
    points = np.concatenate([markers, got.points[:, others]], axis=1)
    has = np.isfinite(markers).all(axis=2)
    had = base.labelled()
    same = (has == had) & (~has | (np.abs(np.nan_to_num(markers - base.points[:, :n])).max(axis=2) < 0.05))
    manual = ~same
    confidence = np.where(manual, has.astype(np.float64), np.where(has, base.confidence, 0.0))
    return LabelledState(list(base.markers), points, confidence, manual)
