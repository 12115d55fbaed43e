"""Model files: a versioned, documented JSON format with a checksum. No pickles.

Layout (``format: mocaplabel-model``, ``version: 1``)::

    {
      "format": "mocaplabel-model",
      "version": 1,
      "sha256": "<hex sha256 of the canonical JSON of payload>",
      "payload": {
        "motion": "gait",
        "marker_model": {... marker-model document ...},
        "decide_ratio": 0.1, "min_votes": 1,  # older files also hold "node_budget" (ignored: the
                                              # Labeller's LabellingOptions decide the budget)
        "meta": {"code_version": ..., "created": ..., "training": {...}},
        "solvers": [                       # solvers[0] is the full solver
          {"markers": [model indices], "n_model": 15,
           "kinds": [..], "idx": [[a, b, c, d], ..],   # Table 4.1 function and marker indices
           "lo": [..], "hi": [..],                      # open acceptance interval per weak classifier
           "gains": [..], "mean": [..], "std": [..],    # selection gain; training mean/std (scoring)
           "hit_rates": [per model marker, null off the subset],
           "fallback_widen": 1.25,                      # wide tier (1 = none; absent in older files)
           "fallback_max_violations": 3,                # strict classifiers a wide-tier answer may fail
           "score_precision": [..]}                     # upper triangle of the typicality score's inverse
                                                        # covariance (absent: diagonal score)
        ],
        "verifier": {                      # optional (absent: not fitted); see mocaplabel.verify
          "mean": [..], "std": [..],       # per classifier of solvers[0], on its training frames
          "loadings": [[..] * rank, ..],   # classifiers x rank factor loadings of the correlation
          "uniqueness": [..],              # per classifier, > 0 (correlation = L L' + diag(uniqueness))
          "shrinkage": 0.3,                # weight of the identity, and of the between-subject
          "between": 3.0},                 # variance, already folded into the two above
        "subject_prior": {                 # optional (absent: not fitted); see mocaplabel.subject
          "mean": [..],                    # per classifier of solvers[0], over all training frames
          "std": [..],                     # pooled within-subject standard deviation, > 0
          "loadings": [[..] * rank, ..],   # factor loadings of the within-subject correlation
          "uniqueness": [..],              # per classifier, > 0 (shrinkage folded in)
          "shrinkage": 0.3}
      }
    }

A model by body part (:meth:`LabellingModel.composite`, a marker model that declares ``parts``) is
written as ``version: 2``; its payload holds no solver of its own, one ordinary payload per part
instead (each with its part's marker model, its solvers, verifier, subject prior and rules), and one
checksum covers them all::

    {"format": "mocaplabel-model", "version": 2, "sha256": "...",
     "payload": {"motion": "gait", "marker_model": {... the whole marker model, with "parts" ...},
                 "meta": {...}, "parts": [{... a version-1 payload ...}, ...]}}

Version-1 files (every model without parts) are written and read as before.

A model whose rules ask for ``verify_markers`` must carry a verifier for its full solver's classifiers,
one whose rules ask for ``adapt_subject`` a subject prior.

Canonical JSON = ``json.dumps(payload, sort_keys=True, separators=(",", ":"), allow_nan=False)``;
floats round-trip exactly. A file whose checksum does not match is refused, never half-loaded.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from pathlib import Path

import numpy as np

from .atomic import write_bytes_atomically
from .errors import MarkerModelError, ModelFormatError
from .kernels import FeatureKind
from .markers import MarkerModel, with_builtin_aliases
from .model import LabellingModel
from .solver import Solver
from .subject import SubjectPrior
from .verify import Verifier

FORMAT = "mocaplabel-model"
VERSION = 1
PARTS_VERSION = 2  # a model by body part


def _canonical(payload: dict) -> bytes:
    return json.dumps(payload, sort_keys=True, separators=(",", ":"), allow_nan=False).encode()


def _nan_to_none(a: np.ndarray) -> list:
    return [None if not np.isfinite(x) else float(x) for x in a]


def _precision_entry(precision: np.ndarray | None) -> dict:
    """The score's precision matrix as its upper triangle, row by row (it is symmetric)."""
    if precision is None:
        return {}
    return {"score_precision": [float(x) for x in precision[np.triu_indices(len(precision))]]}


def _precision_from(d: dict, j: int, problems: list[str]) -> np.ndarray | None:
    if "score_precision" not in d:
        return None  # older files and score_shrinkage 1: diagonal scores
    tri = np.array(d["score_precision"], dtype=float)
    if tri.shape != (j * (j + 1) // 2,) or not np.isfinite(tri).all():
        problems.append("score_precision is not the upper triangle of a classifiers x classifiers matrix")
        return None
    out = np.zeros((j, j))
    out[np.triu_indices(j)] = tri
    out = out + np.triu(out, 1).T
    if j and np.linalg.eigvalsh(out).min() <= 0:  # a negative score would flip the decision rule
        problems.append("score_precision is not positive definite")
        return None
    return out


def solver_payload(solver: Solver, rates: np.ndarray | None = None) -> dict:
    """One fitted solver in the file layout; ``rates`` None writes unmeasured (null) hit rates."""
    rates = np.full(int(solver.n_model_), np.nan) if rates is None else np.asarray(rates, dtype=float)
    return {
        "markers": [int(x) for x in solver.markers_],
        "n_model": int(solver.n_model_),
        "kinds": [int(x) for x in solver.kinds_],
        "idx": [[int(v) for v in row] for row in solver.idx_],
        "lo": [float(x) for x in solver.lo_],
        "hi": [float(x) for x in solver.hi_],
        "gains": [float(x) for x in solver.gains_],
        "mean": [float(x) for x in solver.mean_],
        "std": [float(x) for x in solver.std_],
        "hit_rates": _nan_to_none(rates),
        "fallback_widen": float(solver.fallback_widen),
        "fallback_max_violations": int(solver.fallback_max_violations),
        **_precision_entry(solver.score_precision_),
    }


def to_payload(model: LabellingModel) -> dict:
    if model.parts:
        return {"motion": model.motion, "marker_model": model.marker_model.to_dict(), "meta": model.meta,
                "parts": [to_payload(p) for p in model.parts]}
    solvers = [solver_payload(s, rates) for s, rates in zip(model.solvers, model.hit_rates, strict=True)]
    return {
        "motion": model.motion,
        "marker_model": model.marker_model.to_dict(),
        "decide_ratio": float(model.decide_ratio),
        "min_votes": int(model.min_votes),
        "meta": model.meta,
        "solvers": solvers,
        **({} if model.verifier is None else {"verifier": model.verifier.to_dict()}),
        **({} if model.subject_prior is None else {"subject_prior": model.subject_prior.to_dict()}),
    }


def dumps(model: LabellingModel) -> bytes:
    payload = to_payload(model)
    body = _canonical(payload)
    digest = hashlib.sha256(body).hexdigest()
    version = PARTS_VERSION if model.parts else VERSION
    doc = {"format": FORMAT, "version": version, "sha256": digest, "payload": payload}
    return json.dumps(doc, sort_keys=True, separators=(",", ":"), allow_nan=False).encode()


def solver_from(d: dict, n_model: int) -> tuple[Solver, np.ndarray]:
    """One solver, checked structurally first: the compiled search indexes arrays with these numbers,
    so a checksummed but inconsistent file must be refused here rather than crash the process there."""
    markers = np.array(d["markers"], dtype=np.int64)
    kinds = np.array(d["kinds"], dtype=np.int64)
    idx = np.array(d["idx"], dtype=np.int64)
    arrays = {k: np.array(d[k], dtype=float) for k in ("lo", "hi", "gains", "mean", "std")}
    rates = np.array([np.nan if x is None else x for x in d["hit_rates"]], dtype=float)
    j = len(kinds)
    problems = []
    if int(d["n_model"]) != n_model:
        problems.append(f"n_model {d['n_model']} != {n_model} markers")
    if markers.ndim != 1 or not len(markers) or len(set(markers.tolist())) != len(markers) \
            or markers.min() < 0 or markers.max() >= n_model:
        problems.append("markers out of range")
    if idx.shape != (j, 4) or (j and (idx.min() < 0 or idx.max() >= n_model)) \
            or not np.isin(idx, markers).all():
        problems.append("classifier marker indices out of range")
    if kinds.ndim != 1 or (j and (kinds.min() < min(FeatureKind) or kinds.max() > max(FeatureKind))):
        problems.append("unknown geometric function")
    if any(a.shape != (j,) for a in arrays.values()):
        problems.append("classifier arrays of unequal length")
    if rates.shape != (n_model,):
        problems.append("hit_rates length")
    widen = d.get("fallback_widen", 1.0)  # files written before the wide tier existed search strictly
    if isinstance(widen, bool) or not isinstance(widen, int | float) or not 1.0 <= widen <= 4.0:
        problems.append("fallback_widen outside 1..4")
    cap = d.get("fallback_max_violations")  # absent (files before it): the Solver's default
    if cap is not None and (isinstance(cap, bool) or not isinstance(cap, int) or not 0 <= cap <= j):
        problems.append("fallback_max_violations is not a count of classifiers")
    precision = _precision_from(d, j, problems)
    if problems:
        raise ModelFormatError(f"model solver is inconsistent: {'; '.join(problems)}")
    extra = {} if cap is None else {"fallback_max_violations": int(cap)}
    s = Solver(markers=markers.tolist(), fallback_widen=float(widen), **extra)
    s.markers_ = markers
    s.n_model_ = n_model
    s.set_fitted(kinds, idx, arrays["lo"], arrays["hi"], arrays["gains"], arrays["mean"], arrays["std"],
                 precision)
    return s, rates


def loads(data: bytes) -> LabellingModel:
    """Parse and verify a model; raises ModelFormatError with one readable line."""
    try:
        doc = json.loads(data)
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ModelFormatError(f"model file is not valid JSON ({exc.__class__.__name__})") from None
    if not isinstance(doc, dict) or doc.get("format") != FORMAT:
        raise ModelFormatError(f"not a mocaplabel model (expected format {FORMAT!r})")
    if doc.get("version") not in (VERSION, PARTS_VERSION):
        raise ModelFormatError(
            f"model format version {doc.get('version')!r} is not supported (this reads {VERSION} and "
            f"{PARTS_VERSION})"
        )
    payload = doc.get("payload")
    if not isinstance(payload, dict):
        raise ModelFormatError("model file has no payload")
    if hashlib.sha256(_canonical(payload)).hexdigest() != doc.get("sha256"):
        raise ModelFormatError("model checksum mismatch: the file is corrupted or was edited")
    if doc["version"] == PARTS_VERSION:
        return _composite_from(payload)
    return _model_from(payload)


def _composite_from(payload: dict) -> LabellingModel:
    """A model by body part: every part an ordinary payload, checked as one."""
    parts = payload.get("parts")
    if not isinstance(parts, list) or not parts or not all(isinstance(p, dict) for p in parts):
        raise ModelFormatError("model by body part has no part payloads")
    try:
        marker_model = with_builtin_aliases(MarkerModel.from_dict(payload["marker_model"]))
        models = [_model_from(p) for p in parts]
        for m in models:  # a part reads the spellings its whole marker model has gained since
            m.marker_model = dataclasses.replace(m.marker_model, aliases={
                k: v for k, v in marker_model.aliases.items() if k in m.markers})
        return LabellingModel.composite(marker_model, models,
                                        motion=str(payload["motion"]), meta=dict(payload.get("meta", {})))
    except (KeyError, TypeError, ValueError, MarkerModelError) as exc:
        raise ModelFormatError(f"model payload is malformed: {exc}") from None


def _model_from(payload: dict) -> LabellingModel:
    """An ordinary model (one full solver and its partial solvers) from its payload."""
    try:
        marker_model = with_builtin_aliases(MarkerModel.from_dict(payload["marker_model"]))
        pairs = [solver_from(d, marker_model.n) for d in payload["solvers"]]
        if not pairs:
            raise ModelFormatError("model has no solver")
        verifier = _verifier_from(payload, len(pairs[0][0].kinds_))
        prior = _prior_from(payload, len(pairs[0][0].kinds_))
        model = LabellingModel(
            marker_model=marker_model,
            solvers=[p[0] for p in pairs],
            hit_rates=[p[1] for p in pairs],
            motion=str(payload["motion"]),
            decide_ratio=float(payload.get("decide_ratio", 0.1)),
            min_votes=int(payload.get("min_votes", 1)),
            meta=dict(payload.get("meta", {})),
            verifier=verifier,
            subject_prior=prior,
        )
    except (KeyError, TypeError, ValueError, MarkerModelError) as exc:
        raise ModelFormatError(f"model payload is malformed: {exc}") from None
    if model.rules.verify_markers and model.verifier is None:
        raise ModelFormatError("model rules ask for verify_markers but the model has no verifier")
    if model.rules.adapt_subject and model.subject_prior is None:
        raise ModelFormatError("model rules ask for adapt_subject but the model has no subject prior")
    if model.rules.adapt_subject and not model.rules.occlusion_search:
        raise ModelFormatError("model rules ask for adapt_subject without occlusion_search, which it needs")
    return model


def _verifier_from(payload: dict, n_classifiers: int) -> Verifier | None:
    """The optional verifier, checked against the full solver it was fitted for."""
    return _fitted_block(payload, "verifier", Verifier, n_classifiers)


def _prior_from(payload: dict, n_classifiers: int) -> SubjectPrior | None:
    """The optional subject prior, checked against the full solver it was fitted for."""
    return _fitted_block(payload, "subject_prior", SubjectPrior, n_classifiers)


def _fitted_block(payload: dict, key: str, cls, n_classifiers: int):
    """An optional block of per-classifier statistics (``cls.from_dict``), None when absent."""
    if key not in payload:
        return None
    what = key.replace("_", " ")
    try:
        block = cls.from_dict(payload[key])
    except (KeyError, TypeError, ValueError) as exc:
        raise ModelFormatError(f"model {what} is malformed: {exc}") from None
    if len(block.mean) != n_classifiers:
        raise ModelFormatError(f"model {what} covers {len(block.mean)} classifiers, the full solver has "
                               f"{n_classifiers}")
    return block


def save(model: LabellingModel, path: str | Path) -> None:
    """Write atomically: a crash mid-write never leaves a half model at ``path``."""
    path = Path(path)
    # 0o644: mkstemp makes files owner-only; a model is meant to be read by other users and services
    write_bytes_atomically(path, dumps(model), mode=0o644)


def load(path: str | Path) -> LabellingModel:
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise ModelFormatError(f"cannot read model {path}: {exc.strerror}") from None
    return loads(data)
