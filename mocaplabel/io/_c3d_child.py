"""The only code that lets ezc3d touch a file. It runs in a child interpreter, never in the caller.

Why a separate program: ezc3d is C++ and malformed headers can make it segfault or allocate without bound.
``c3d-corpus/sample_18__bad_parameter_section.c3d`` and ``sample_22__BKINtechnologies.c3d`` make it
allocate 12.6 GB for ~20 s before it gives up (on a smaller machine the OOM killer ends the process);
read with ``ignore_bad_formatting`` sample_18 then segfaults. Any of this would take a server or a Celery
worker down with it. Each request runs under an address-space cap, so those files fail in milliseconds.

The script is started as ``python -P _c3d_child.py`` and imports only numpy, ezc3d and the standard
library (plus ``_units.py`` by path): a start costs ~0.1 s and nothing of mocaplabel runs in it.

Protocol: one JSON object per line on stdin (a request), one JSON object per line on the original stdout
(the reply). Arrays never travel as pickles: they go through ``.npz`` files the parent names and reads
back with ``allow_pickle=False``. The child is reused for the next request only after a clean reply.

Requests:
  Every request may carry "memory_budget": bytes of address space it may add to what the child maps.
  {"op": "read", "path": P, "out": NPZ}  -> NPZ holds points (T, N, 3) float64 in file units and
      residuals (T, N) float64; the reply carries the POINT parameters and a few header facts.
  {"op": "write", "arrays": NPZ, "out": C3D, "source": P|null, "marker_names": [...], "rate": R,
      "vertical_axis": 0|1|2, "group": {NAME: value, ...}}  -> C3D written and read back once to check
      it. NPZ holds labelled (T, n, 3), extra (T, k, 3) and residuals (T, n) for the labelled channels;
      "group" becomes the parameter group MOCAPLABEL (replacing one the source carries).
Replies: {"ok": true, ...} or {"ok": false, "kind": "format"|"value", "error": "one line"}.
"""

from __future__ import annotations

import importlib.util
import json
import math
import os
import resource
import sys
from pathlib import Path
from typing import Any

import ezc3d
import numpy as np

# Parameters of POINT that list model outputs (angles, forces...) rather than markers. Vicon also names
# its own lists in POINT:TYPE_GROUPS (pairs: plural list name, singular type name).
MODEL_OUTPUT_LISTS = ("ANGLES", "FORCES", "MOMENTS", "POWERS", "MODELED_MARKERS")
GROUP = "MOCAPLABEL"  # the parameter group the writer fills (see _c3d.py for its parameters)


def _load_units() -> Any:
    # by path: this script must not import the mocaplabel package (see the module docstring)
    spec = importlib.util.spec_from_file_location("_mocaplabel_units", Path(__file__).with_name("_units.py"))
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


_units = _load_units()


class RequestError(Exception):
    """A request the child refuses; ``kind`` tells the parent which exception to raise."""

    def __init__(self, message: str, kind: str = "format") -> None:
        super().__init__(message)
        self.kind = kind


def open_c3d(path: str) -> Any:
    """Parse strictly. ezc3d's ignore_bad_formatting is never used: on this corpus it recovers nothing
    usable (two unnamed points of sample_22) and on sample_18 it allocates 12 GB, then segfaults."""
    return ezc3d.c3d(path)


def _jsonable(value: Any) -> Any:
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if isinstance(value, (np.integer, np.floating)):
        return value.item()
    return value


def concat_param(group: dict, name: str) -> list:
    """NAME, NAME2, NAME3... joined: C3D caps a parameter at 255 entries, so >255 points spill over."""
    out = list(group.get(name, {}).get("value", []))
    i = 2
    while f"{name}{i}" in group:
        out.extend(group[f"{name}{i}"]["value"])
        i += 1
    return out


def model_output_names(point: dict) -> set[str]:
    names: set[str] = set()
    lists = set(MODEL_OUTPUT_LISTS)
    type_groups = [str(v).strip() for v in point.get("TYPE_GROUPS", {}).get("value", [])]
    lists.update(type_groups[0::2])
    for key in lists:
        if key in point and point[key]["type"] == -1:  # CHAR parameters only
            names.update(str(v).strip() for v in concat_param(point, key))
    names.discard("")
    return names


def do_read(req: dict) -> dict:
    c = open_c3d(req["path"])
    data = c["data"]
    pts = np.asarray(data["points"], dtype=np.float64)
    res = np.asarray(data["meta_points"]["residuals"], dtype=np.float64)
    points = np.ascontiguousarray(pts[:3].transpose(2, 1, 0))  # (3|4, N, T) -> (T, N, 3)
    residuals = np.ascontiguousarray(res[0].T) if res.size else np.zeros(points.shape[:2])
    np.savez(req["out"], points=points, residuals=residuals)
    params = c["parameters"]
    point = {k: _jsonable(v["value"]) for k, v in params["POINT"].items() if k != "__METADATA__"}
    header = c["header"]
    subjects = params.get("SUBJECTS", {})
    analog_rate = np.asarray(params.get("ANALOG", {}).get("RATE", {}).get("value", []), dtype=float).ravel()
    return {
        "point": point,
        "model_outputs": sorted(model_output_names(params["POINT"])),
        "header_rate": float(header["points"]["frame_rate"]),
        "first_frame": int(header["points"]["first_frame"]),
        "groups": [g for g in params if not g.startswith("__")],
        "analog_rate": float(analog_rate[0]) if analog_rate.size else 0.0,
        "n_analog_channels": int(np.asarray(data["analogs"]).shape[1]),
        # who was captured (Vicon, Qualisys and Motion Analysis write SUBJECTS:NAMES): shown to clinicians
        "subjects": [n for n in (str(v).strip() for v in concat_param(subjects, "NAMES")) if n],
    }


def _unit_factor(unit: str) -> float:
    factor = _units.mm_per_unit(unit)
    if factor is None:
        raise RequestError(f"unknown POINT:UNITS {unit!r} in the source")
    return factor


def _set(group: dict, name: str, value: Any) -> None:
    if name in group:
        group[name]["value"] = value
    else:
        group[name] = {
            "type": -1 if isinstance(value, list) else 4,
            "description": "",
            "is_locked": False,
            "value": value,
        }


def _residual_bytes(res_byte: np.ndarray, n_channels: int) -> np.ndarray:
    """(7, n_channels, T) camera_masks that put ``res_byte`` (new channels first) into the residual byte.

    The C3D specification keeps the residual in the low byte of a point's fourth word and the camera
    mask in the high byte, which is where py-c3d, BTK/Mokka and Vicon read them; ezc3d 1.7 swaps the two
    (its "residual" is written to the high byte, its camera mask to the low one). So the residual a
    spec reader must see goes in through ezc3d's camera mask, and ezc3d's residual stays 0, i.e. no
    cameras: the point was labelled from the cloud, not measured again. 7 bits: 0..127."""
    out = np.zeros((7, n_channels, res_byte.shape[1]), dtype=bool)
    b = np.clip(res_byte, 0, 127).astype(np.int64)
    out[:, : b.shape[0]] = np.stack([(b >> k) & 1 for k in range(7)]).astype(bool)
    return out


def _set_group(c: Any, values: dict[str, Any]) -> None:
    """Fill the parameter group MOCAPLABEL, overwriting the values an earlier labelling left in it."""
    params = c["parameters"]
    for name, value in values.items():
        text = isinstance(value, list) and bool(value) and isinstance(value[0], str)
        value = list(value) if text else np.asarray(value, dtype=np.float64)
        if GROUP in params and name in params[GROUP]:
            params[GROUP][name]["value"] = value
        else:
            c.add_parameter(GROUP, name, value)


_SCREEN = {0: ("+Y", "+X"), 1: ("+X", "+Y"), 2: ("+X", "+Z")}  # vertical axis -> (X_SCREEN, Y_SCREEN)


def _drop_spill_over(group: dict) -> None:
    # ezc3d rebuilds LABELS2, DESCRIPTIONS2... from a LABELS longer than 255; stale ones would be duplicated
    for key in list(group):
        if key[-1].isdigit() and key.rstrip("0123456789") in ("LABELS", "DESCRIPTIONS", "UNITS"):
            del group[key]


_ANALOG_PER_CHANNEL = ("LABELS", "DESCRIPTIONS", "UNITS", "SCALE", "OFFSET")
# lists ezc3d indexes per channel without a bounds check, and what a missing entry becomes
_PADDED = {"LABELS": lambda i: f"A{i + 1}", "SCALE": lambda i: 1.0, "OFFSET": lambda i: 0}


def _fit_analog_channels(c: Any) -> None:
    """Make ANALOG's per-channel lists as long as the channels stored, which ezc3d's writer insists on.

    Files often list more channels than ANALOG:USED (sample_01: 32 labels, 16 channels); the surplus
    describes nothing and is cut. A channel with SCALE 0 (always 0) gets SCALE 1: ezc3d divides by the
    scale when writing, and 0/0 would turn its zeros into NaN. A SCALE or OFFSET shorter than the channels
    (sample_11, EVaRT: 24 scales for 28 channels) is padded with 1 and 0: ezc3d reads past the end of the
    list for the others, so without the padding the written file held whatever memory followed it.
    """
    analog = c["parameters"].get("ANALOG")
    if analog is None:
        return
    n = int(np.asarray(c["data"]["analogs"]).shape[1])
    for name in _ANALOG_PER_CHANNEL:
        if name not in analog:
            continue
        spill = [k for k in analog if k != name and k.startswith(name) and k[len(name) :].isdigit()]
        values = concat_param(analog, name)
        if not spill and (len(values) == n or (len(values) < n and name not in _PADDED)):
            continue
        values = values[:n]
        if name in _PADDED:
            values += [_PADDED[name](i) for i in range(len(values), n)]
        for key in spill:
            del analog[key]
        analog[name]["value"] = list(values) if analog[name]["type"] == -1 else np.asarray(values)
    if "SCALE" in analog:
        scale = np.asarray(analog["SCALE"]["value"], dtype=np.float64).ravel()
        if (scale == 0).any():
            analog["SCALE"]["value"] = np.where(scale == 0, 1.0, scale)


def _fit_analog_rate(c: Any, point_rate: float, n_frames: int) -> None:
    """Make ANALOG:RATE the rate the stored samples have (samples per frame x POINT:RATE), which ezc3d's
    writer insists on. Some writers store another: EVaRT's sample_11 says 1000 Hz over 16 samples per
    60 Hz frame (960 Hz, which its header's own analog rate says too)."""
    analog = c["parameters"].get("ANALOG")
    n_samples = int(np.asarray(c["data"]["analogs"]).shape[2])
    if analog is None or "RATE" not in analog or n_frames == 0 or n_samples % n_frames:
        return
    stored = point_rate * (n_samples // n_frames)
    rate = np.asarray(analog["RATE"]["value"], dtype=np.float64).ravel()
    if n_samples and (not rate.size or not math.isclose(float(rate[0]), stored, rel_tol=1e-6)):
        analog["RATE"]["value"] = np.array([stored])


def _word(value: int) -> int:
    """An unsigned 16-bit word as the signed INTEGER a C3D parameter stores."""
    return value - 65536 if value > 32767 else value


def _fit_trial_range(c: Any, n_frames: int) -> None:
    """TRIAL:ACTUAL_START_FIELD/END_FIELD (two 16-bit words each, low first) spanning the frames written.

    py-c3d takes the frame range from them rather than the header; a source cut shorter by a tool that
    kept them (the bundled sample: 141..571 for 300 frames) makes it read past the end of the file."""
    trial = c["parameters"].get("TRIAL")
    if not trial or "ACTUAL_START_FIELD" not in trial or "ACTUAL_END_FIELD" not in trial:
        return
    words = [int(v) & 0xFFFF for v in np.ravel(trial["ACTUAL_START_FIELD"]["value"])] + [0, 0]
    start = words[0] + (words[1] << 16)
    if start < 1:
        start = int(c["header"]["points"]["first_frame"]) + 1
    end = start + n_frames - 1
    _set(trial, "ACTUAL_START_FIELD", np.array([_word(start & 0xFFFF), _word(start >> 16)]))
    _set(trial, "ACTUAL_END_FIELD", np.array([_word(end & 0xFFFF), _word(end >> 16)]))


def do_write(req: dict) -> dict:
    with np.load(req["arrays"], allow_pickle=False) as z:
        labelled = np.asarray(z["labelled"], dtype=np.float64)
        extra = np.asarray(z["extra"], dtype=np.float64)
        labelled_res = np.asarray(z["residuals"], dtype=np.float64)
    n_frames = labelled.shape[0]
    names = [*req["marker_names"], *(f"*{i}" for i in range(extra.shape[1]))]
    new_xyz = np.concatenate([labelled, extra], axis=1).transpose(2, 1, 0)  # (3, n+k, T)
    new_res = np.where(np.isfinite(new_xyz).all(axis=0), 0.0, -1.0)[None]
    res_byte = np.zeros(new_res.shape[1:], dtype=np.int64)  # (n+k, T)
    res_byte[: labelled.shape[1]] = np.where(new_res[0, : labelled.shape[1]] < 0, 0, labelled_res.T)
    new_xyz = np.where(np.isfinite(new_xyz).all(axis=0)[None], new_xyz, np.nan)

    if req["source"] is not None:
        c = open_c3d(req["source"])
        point = c["parameters"]["POINT"]
        src_rate = float(np.ravel(point["RATE"]["value"])[0])
        if not math.isclose(src_rate, float(req["rate"]), rel_tol=1e-6):
            raise RequestError(f"rate {req['rate']} differs from the source's POINT:RATE {src_rate}", "value")
        src_pts = np.asarray(c["data"]["points"], dtype=np.float64)
        if src_pts.shape[2] != n_frames:
            raise RequestError(f"{n_frames} frames given but the source has {src_pts.shape[2]}", "value")
        src_labels = [str(v).strip() for v in concat_param(point, "LABELS")][: src_pts.shape[1]]
        outputs = model_output_names(point)
        keep = [i for i, lab in enumerate(src_labels) if lab in outputs]
        clash = set(names) & {src_labels[i] for i in keep}
        if clash:
            raise RequestError(f"channel names {sorted(clash)} are also model outputs of the source", "value")
        kept_xyz = src_pts[:3, keep, :]
        modelled = {str(v).strip() for v in concat_param(point, "MODELED_MARKERS")}
        if "MODELED_MARKER_UNITS" not in point and keep:
            # modelled markers are positions in POINT:UNITS, which becomes mm below
            units = concat_param(point, "UNITS")
            factor = _unit_factor(str(units[0])) if units else 1.0
            rows = [j for j, i in enumerate(keep) if src_labels[i] in modelled]
            kept_xyz[:, rows, :] *= factor
        src_res = np.asarray(c["data"]["meta_points"]["residuals"], dtype=np.float64)
        kept_res = src_res[:, keep, :] if src_res.size else np.zeros((1, len(keep), n_frames))
        descs = concat_param(point, "DESCRIPTIONS")
        kept_desc = [str(descs[i]) if len(descs) == len(src_labels) else "" for i in keep]
        all_names = names + [src_labels[i] for i in keep]
        xyz = np.concatenate([new_xyz, kept_xyz], axis=1)
        res = np.concatenate([new_res, kept_res], axis=1)
        desc = [""] * len(names) + kept_desc
        _drop_spill_over(point)
        _fit_analog_channels(c)
        _fit_analog_rate(c, src_rate, n_frames)
        _fit_trial_range(c, n_frames)
    else:
        c = ezc3d.c3d()
        point = c["parameters"]["POINT"]
        _set(point, "RATE", np.array([float(req["rate"])]))
        x_screen, y_screen = _SCREEN[int(req["vertical_axis"])]
        c.add_parameter("POINT", "X_SCREEN", [x_screen])
        c.add_parameter("POINT", "Y_SCREEN", [y_screen])
        all_names, xyz, res, desc = names, new_xyz, new_res, [""] * len(names)

    _set(point, "LABELS", list(all_names))
    _set(point, "DESCRIPTIONS", desc)
    _set(point, "UNITS", ["mm"])
    # ezc3d writes float data with a header scale of -1; a POINT:SCALE copied from an integer-era
    # source (walkNorm: -0.229) then contradicts the header and py-c3d refuses the file. For float data
    # the scale only sizes the residual byte, so -1 (1-unit residual steps) is the consistent value.
    _set(point, "SCALE", np.array([-1.0]))
    _set_group(c, req.get("group") or {})
    analogs = np.array(c["data"]["analogs"], dtype=np.float64)
    c["data"]["points"] = np.concatenate([xyz, np.ones((1, *xyz.shape[1:]))], axis=0)
    c["data"]["meta_points"] = {"residuals": res, "camera_masks": _residual_bytes(res_byte, xyz.shape[1])}
    c.write(req["out"])

    check = ezc3d.c3d(req["out"])
    got = concat_param(check["parameters"]["POINT"], "LABELS")
    if [g.strip() for g in got] != list(all_names) or check["data"]["points"].shape[2] != n_frames:
        raise RequestError("the written file does not read back with the channels and frames given")
    # C3D stores float32: a source value below float32's smallest normal (EVaRT's -1e-307) reads back 0
    tiny = float(np.finfo(np.float32).tiny)
    if not np.allclose(check["data"]["analogs"], analogs, rtol=1e-6, atol=tiny, equal_nan=True):
        raise RequestError("the written file does not read back the source's analog values")
    return {"n_channels": len(all_names)}


OPS = {"read": do_read, "write": do_write}


def _mapped_bytes() -> int | None:
    try:
        with open("/proc/self/statm") as fh:
            return int(fh.read().split()[0]) * resource.getpagesize()
    except (OSError, ValueError, IndexError):
        return None


def _limit_memory(budget: int | None) -> None:
    # A malformed header can make ezc3d allocate without bound (sample_18: 12.6 GB); under the cap the
    # allocation fails at once with std::bad_alloc instead of taking the machine's memory. The cap is
    # set above what is mapped now, so memory kept from an earlier request does not count against it.
    _, hard = resource.getrlimit(resource.RLIMIT_AS)
    mapped = _mapped_bytes()
    if not budget or mapped is None:
        soft = hard
    else:
        soft = mapped + int(budget)
        if hard != resource.RLIM_INFINITY:
            soft = min(soft, hard)
    resource.setrlimit(resource.RLIMIT_AS, (soft, hard))


def serve() -> None:
    # ezc3d prints to stdout from C++; keep the protocol on a private copy of the original stdout.
    reply_fd = os.dup(1)
    os.dup2(2, 1)
    replies = os.fdopen(reply_fd, "w", encoding="utf-8")
    for line in sys.stdin:
        if not line.strip():
            continue
        try:
            req = json.loads(line)
            _limit_memory(req.get("memory_budget"))
            reply = {"ok": True, **OPS[req["op"]](req)}
        except RequestError as exc:
            reply = {"ok": False, "kind": exc.kind, "error": str(exc)}
        except Exception as exc:  # ezc3d raises RuntimeError, ValueError, OSError, IndexError...
            reply = {"ok": False, "kind": "format", "error": f"{type(exc).__name__}: {exc}"}
        replies.write(json.dumps(reply) + "\n")
        replies.flush()


if __name__ == "__main__":
    serve()
