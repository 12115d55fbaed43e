"""The QA report of one labelled trial: per-marker coverage and confidence, as JSON and as an HTML page.

Input is the labeller's output for the trial (``TrialLabels``: assignment (T, n) candidate index or -1,
confidence (T, n) in [0, 1]); nothing here reads a trial file. Plots are inline SVG made by matplotlib,
so the page is one self-contained document a clinic can save or mail.
"""

from __future__ import annotations

import html
import io
from typing import Any

import numpy as np

LOW_CONFIDENCE = 0.5  # below this a labelled sample is flagged for review


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """(start, length) of each run of True in a 1-D bool array."""
    if mask.size == 0:
        return []
    padded = np.concatenate([[False], mask, [False]]).astype(np.int8)
    edges = np.flatnonzero(np.diff(padded))
    return [(int(s), int(e - s)) for s, e in zip(edges[::2], edges[1::2], strict=True)]


def build_report(
    markers: list[str], assignment: np.ndarray, confidence: np.ndarray, rate: float, **about: Any
) -> dict[str, Any]:
    """JSON-ready summary. assignment, confidence: (T, n). ``about`` (trial id, motion, model version …) is
    copied into the result unchanged."""
    assignment = np.asarray(assignment)
    confidence = np.asarray(confidence, dtype=np.float64)
    n_frames = int(assignment.shape[0]) if assignment.ndim == 2 else 0
    labelled = assignment >= 0 if n_frames else np.zeros((0, len(markers)), dtype=bool)
    per_marker = []
    for j, name in enumerate(markers):
        seen = labelled[:, j]
        conf = confidence[seen, j] if n_frames else np.zeros(0)
        gaps = _runs(~seen)
        per_marker.append(
            {
                "marker": name,
                "coverage": float(seen.mean()) if n_frames else 0.0,
                "labelled_frames": int(seen.sum()),
                "mean_confidence": float(conf.mean()) if conf.size else None,
                "min_confidence": float(conf.min()) if conf.size else None,
                "low_confidence_frames": int((conf < LOW_CONFIDENCE).sum()),
                "gaps": len(gaps),
                "longest_gap_frames": max((g[1] for g in gaps), default=0),
            }
        )
    conf_all = confidence[labelled] if n_frames else np.zeros(0)
    return {
        **about,
        "n_frames": n_frames,
        "rate": float(rate),
        "duration_s": n_frames / rate if rate else None,
        "markers": per_marker,
        "overall": {
            "coverage": float(labelled.mean()) if labelled.size else 0.0,
            "mean_confidence": float(conf_all.mean()) if conf_all.size else None,
            "frames_fully_labelled": int(labelled.all(axis=1).sum()) if n_frames else 0,
        },
        "timeline": {
            # Per-frame fraction of markers labelled and their median confidence: what the plots show.
            "coverage": labelled.mean(axis=1).round(4).tolist() if n_frames else [],
            "median_confidence": [
                float(np.median(confidence[t, labelled[t]])) if labelled[t].any() else 0.0
                for t in range(n_frames)
            ],
        },
    }


def _svg(fig: Any) -> str:
    buf = io.StringIO()
    fig.savefig(buf, format="svg", bbox_inches="tight")
    text = buf.getvalue()
    return text[text.index("<svg") :]


def render_plots(
    markers: list[str], assignment: np.ndarray, confidence: np.ndarray, rate: float
) -> dict[str, str]:
    """{'coverage': svg, 'confidence': svg}: the coverage timeline per marker (one row per marker, dark
    where labelled, coloured by confidence) and the confidence distribution per marker."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    from matplotlib.figure import Figure

    assignment = np.asarray(assignment)
    confidence = np.asarray(confidence, dtype=np.float64)
    n_frames = assignment.shape[0] if assignment.ndim == 2 else 0
    n = len(markers)
    t_end = n_frames / rate if rate else n_frames
    shown = np.where(assignment >= 0, confidence, np.nan).T if n_frames else np.full((n, 1), np.nan)

    fig = Figure(figsize=(10, 0.28 * n + 1.4))
    ax = fig.add_subplot()
    cmap = matplotlib.colormaps["viridis"].with_extremes(bad="#f2dede")
    im = ax.imshow(
        shown,
        aspect="auto",
        interpolation="nearest",
        cmap=cmap,
        vmin=0,
        vmax=1,
        extent=(0, t_end, n - 0.5, -0.5),
    )
    ax.set_yticks(range(n), markers, fontsize=8)
    ax.set_xlabel("time (s)" if rate else "frame")
    ax.set_title("Coverage timeline per marker (pink: not labelled; colour: confidence)")
    fig.colorbar(im, ax=ax, label="confidence", fraction=0.03, pad=0.01)
    coverage_svg = _svg(fig)

    fig = Figure(figsize=(10, 3.6))
    ax = fig.add_subplot()
    data = [confidence[assignment[:, j] >= 0, j] if n_frames else np.zeros(0) for j in range(n)]
    means = [d.mean() if d.size else 0.0 for d in data]
    ax.bar(range(n), means, color="#4c72b0", label="mean confidence")
    mins = [d.min() if d.size else 0.0 for d in data]
    ax.scatter(range(n), mins, color="#c44e52", marker="v", zorder=3, label="minimum")
    ax.axhline(LOW_CONFIDENCE, color="#999999", linestyle="--", linewidth=1)
    ax.set_xticks(range(n), markers, rotation=60, fontsize=8)
    ax.set_ylim(0, 1.02)
    ax.set_ylabel("confidence")
    ax.set_title("Confidence per marker over the trial")
    ax.legend(loc="lower right", fontsize=8)
    confidence_svg = _svg(fig)
    return {"coverage": coverage_svg, "confidence": confidence_svg}


def render_html(report: dict[str, Any], plots: dict[str, str], links: dict[str, str]) -> str:
    e = html.escape
    rows = []
    for m in report["markers"]:
        low = m["coverage"] < 0.9 or (m["mean_confidence"] or 0) < LOW_CONFIDENCE
        mc = "–" if m["mean_confidence"] is None else f"{m['mean_confidence']:.2f}"
        rows.append(
            f'<tr class="{"warn" if low else ""}"><td>{e(m["marker"])}</td>'
            f"<td>{100 * m['coverage']:.1f}%</td><td>{mc}</td><td>{m['low_confidence_frames']}</td>"
            f"<td>{m['gaps']}</td><td>{m['longest_gap_frames']}</td></tr>"
        )
    ov = report["overall"]
    mean_conf = "–" if ov["mean_confidence"] is None else f"{ov['mean_confidence']:.2f}"
    title = f"Labelling report — trial {report.get('trial_id', '')}"
    link_html = " · ".join(f'<a href="{e(url)}">{e(name)}</a>' for name, url in links.items())
    facts = [
        ("motion", report.get("motion")),
        ("model version", report.get("model_version")),
        ("marker model", report.get("marker_model")),
        ("why this marker model", report.get("marker_model_choice")),  # the upload named none
        ("file", report.get("original_name")),
        ("frames", report["n_frames"]),
        ("rate", f"{report['rate']:g} Hz"),
        ("coverage", f"{100 * ov['coverage']:.1f}%"),
        ("mean confidence", mean_conf),
        ("fully labelled frames", ov["frames_fully_labelled"]),
    ]
    fact_html = "".join(f"<dt>{e(k)}</dt><dd>{e(str(v))}</dd>" for k, v in facts if v is not None)
    why = report.get("explanation") or []  # why coverage is low (mocaplabel.coverage)
    why_html = (f'<h2>Why coverage is low</h2><ul id="explanation">{"".join(f"<li>{e(s)}</li>" for s in why)}'
                "</ul>") if why else ""
    return f"""<!doctype html>
<html lang="en"><head><meta charset="utf-8"><title>{e(title)}</title>
<style>
body {{ font-family: system-ui, sans-serif; margin: 24px; color: #222; }}
dl {{ display: grid; grid-template-columns: max-content auto; gap: 2px 16px; }}
dt {{ font-weight: 600; }} dd {{ margin: 0; }}
table {{ border-collapse: collapse; font-size: 14px; }}
td, th {{ border: 1px solid #ddd; padding: 3px 8px; text-align: right; }}
td:first-child {{ text-align: left; font-family: monospace; }}
tr.warn {{ background: #fff3cd; }}
figure {{ margin: 16px 0; }} figure svg {{ max-width: 100%; height: auto; }}
</style></head>
<body>
<h1>{e(title)}</h1>
<p>{link_html}</p>
<dl>{fact_html}</dl>
{why_html}
<figure id="coverage-plot" class="plot">{plots["coverage"]}<figcaption>Coverage timeline per marker
</figcaption></figure>
<figure id="confidence-plot" class="plot">{plots["confidence"]}<figcaption>Confidence per marker
</figcaption></figure>
<h2>Per marker</h2>
<table id="markers"><thead><tr><th>marker</th><th>coverage</th><th>mean confidence</th>
<th>low-confidence frames</th><th>gaps</th><th>longest gap (frames)</th></tr></thead>
<tbody>{"".join(rows)}</tbody></table>
</body></html>
"""
