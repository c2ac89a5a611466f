"""The report page: one self-contained HTML file (figures embedded as base64 PNG, inline CSS)."""

from __future__ import annotations

import base64
import json
import math
from collections.abc import Sequence
from html import escape

from s2i.report.agreement import Agreement

CSS = """
body { font-family: -apple-system, "Segoe UI", Helvetica, Arial, sans-serif; margin: 24px auto; max-width: 1150px;
       color: #222; padding: 0 16px; }
h1 { font-size: 22px; } h2 { font-size: 18px; margin-top: 32px; border-bottom: 1px solid #ddd; padding-bottom: 4px; }
table { border-collapse: collapse; font-size: 13px; margin: 8px 0; }
th, td { border: 1px solid #ddd; padding: 3px 8px; text-align: right; }
th { background: #f4f4f4; } td.l, th.l { text-align: left; }
td.high { color: #1d7268; font-weight: 600; } td.low { color: #c4502f; font-weight: 600; }
img { max-width: 100%; display: block; margin: 8px 0; }
pre { background: #f7f7f7; padding: 8px; font-size: 12px; overflow-x: auto; }
.note { color: #8a6d00; background: #fff8e1; padding: 6px 10px; margin: 4px 0; font-size: 13px; }
.muted { color: #666; font-size: 13px; }
"""


def fmt(x: object, digits: int = 3) -> str:
    """A number for a table cell (NaN and None as an em dash)."""
    if x is None or (isinstance(x, float) and math.isnan(x)):
        return "&mdash;"
    if isinstance(x, float):
        return f"{x:.{digits}f}"
    return escape(str(x))


def img(png: bytes, alt: str) -> str:
    return f'<img alt="{escape(alt)}" src="data:image/png;base64,{base64.b64encode(png).decode()}">'


def kv_table(rows: Sequence[tuple[str, object]], style: str = "") -> str:
    body = "".join(f'<tr><th class="l">{escape(k)}</th><td>{fmt(v)}</td></tr>' for k, v in rows)
    return f'<table style="{style}">{body}</table>' if style else f"<table>{body}</table>"


def summary_section(summary: dict) -> str:
    counts = summary.get("counts", {})
    rows = [
        ("input", summary.get("input")),
        ("output", summary.get("output")),
        ("format", summary.get("format")),
        ("expert", summary.get("expert")),
    ]
    rows += [(f"{k}", v) for k, v in counts.items()]
    rows += [("high share (segments)", summary.get("high_share")), ("utilization", summary.get("utilization"))]
    labels = summary.get("labels")
    if labels:  # what a person's labels did (see the README's labels workflow)
        rows += [
            ("your labels (entries)", labels.get("entries")),
            ("segments labeled by you", labels.get("labeled_segments")),
            ("where you overruled the vote", labels.get("vote_overruled")),
            ("other votes changed since the labeled run", labels.get("unlabeled_votes_changed")),
        ]
    timings = summary.get("timings_s", {})
    t_rows = [(k, float(v)) for k, v in timings.items() if isinstance(v, (int, float))]
    config = json.dumps(summary.get("config", {}), indent=1, default=str)
    return (
        "<h2>Run summary</h2>"
        + kv_table(rows, style="float:left;margin-right:24px")
        + f'<div><p class="muted">timings (s)</p>{kv_table(t_rows)}</div><div style="clear:both"></div>'
        + f"<details><summary>configuration</summary><pre>{escape(config)}</pre></details>"
    )


def demo_table(demos: Sequence[dict], labels: dict[str, str], agree: Agreement | None, threshold: float = 0.5) -> str:
    """Per-demo scores beside the dataset's own labels, with their agreement."""
    has_labels = bool(labels)
    head = ["demo", "length", "segments", "high", "low", "demo score", "s2i label"] + (
        ["dataset label"] if has_labels else []
    )
    out = ["<h2>Demos</h2>"]
    if agree is not None:
        means = ", ".join(f"{k} {v:.3f}" for k, v in agree.mean_score.items())
        out.append(
            kv_table(
                [
                    ("demos with a dataset label", agree.n),
                    ("Spearman (score vs better > okay > worse)", agree.spearman),
                    ("AUC (better outscores worse)", agree.auc),
                    (f"accuracy (score >= {threshold} means better; okay left out)", agree.accuracy),
                    ("mean demo score per label", means),
                ]
            )
        )
    elif has_labels:
        out.append('<p class="muted">too few labeled demos to measure agreement</p>')
    else:
        out.append('<p class="muted">the dataset carries no better/okay/worse labels</p>')
    rows = []
    for d in demos:
        segs = d["segments"]
        high = sum(1 for s in segs if s["quality"] == 1)
        low = sum(1 for s in segs if s["quality"] == 0)
        score = d.get("demo_score")
        score = float("nan") if score is None else float(score)
        label = "&mdash;" if math.isnan(score) else ("high" if score >= threshold else "low")
        cells = [
            f'<td class="l">{escape(d["name"])}</td>',
            f"<td>{d['length']}</td>",
            f"<td>{len(segs)}</td>",
            f"<td>{high}</td>",
            f"<td>{low}</td>",
            f"<td>{fmt(score)}</td>",
            f'<td class="{label}">{label}</td>',
        ]
        if has_labels:
            cells.append(f'<td class="l">{escape(labels.get(d["name"], "")) or "&mdash;"}</td>')
        rows.append("<tr>" + "".join(cells) + "</tr>")
    header = "".join(f'<th class="{"l" if h in ("demo", "dataset label") else ""}">{h}</th>' for h in head)
    out.append(f"<table><tr>{header}</tr>{''.join(rows)}</table>")
    return "".join(out)


def page(title: str, sections: Sequence[str], notes: Sequence[str]) -> str:
    notes_html = "".join(f'<div class="note">{escape(n)}</div>' for n in dict.fromkeys(notes))
    return (
        f'<!DOCTYPE html><html lang="en"><head><meta charset="utf-8"><title>{escape(title)}</title>'
        f"<style>{CSS}</style></head><body><h1>{escape(title)}</h1>{notes_html}{''.join(sections)}</body></html>\n"
    )
