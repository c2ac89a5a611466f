"""The visual report of a run: ``write_report(run_dir)`` renders ``RUN_DIR/report/index.html``.

The page is self-contained (figures embedded as PNG, no scripts, no network): a timeline of every
demo's segments colored by quality, 3D end-effector paths of low-quality segments before and
after optimization, a t-SNE of the segment representations, per-demo scores beside the
dataset's own labels with their agreement, and the run's summary. Run folder contract:
:mod:`s2i.report.run`.
"""

from __future__ import annotations

from pathlib import Path

from s2i.io import atomic_path
from s2i.report import html
from s2i.report.agreement import agreement
from s2i.report.run import Run, dataset_labels, load_run, low_segments

#: Demos per timeline image (one tall image of hundreds of demos would be unreadable).
TIMELINE_ROWS = 60


def render(run: Run, max_paths: int = 12, seed: int = 0) -> str:
    """The report page of ``run`` as an HTML string."""
    from s2i.report import figures  # matplotlib is optional: imported when a report is drawn

    demos = run.demos
    sections = [html.summary_section(run.summary)]
    parts = [
        "<h2>Segments per demo</h2>",
        '<p class="muted">each bar is a demo in time; segments colored by their label</p>',
    ]
    if demos:
        for i in range(0, len(demos), TIMELINE_ROWS):
            parts.append(html.img(figures.timeline(demos[i : i + TIMELINE_ROWS]), f"segment timeline, demos {i + 1}+"))
    else:
        parts.append('<p class="muted">the run processed no demos</p>')
    sections.append("".join(parts))

    lows = list(low_segments(run, max_paths))
    parts = [
        "<h2>Low-quality segments: end-effector paths</h2>",
        '<p class="muted">grey: every step of the segment as recorded; red: the steps kept on the optimized '
        "path (their actions are relabeled to follow it)</p>",
    ]
    if lows:
        parts.append(html.img(figures.paths(lows), "end-effector paths of low-quality segments"))
    else:
        parts.append('<p class="muted">no low-quality segment to show</p>')
    sections.append("".join(parts))

    if run.representations is not None and len(run.representations.z):
        quality = {(d["name"], i): int(s["quality"]) for d in demos for i, s in enumerate(d["segments"])}
        sections.append(
            "<h2>Segment representations</h2>"
            + html.img(figures.tsne(run.representations, quality, seed=seed), "t-SNE of segment representations")
        )

    labels = dataset_labels(run)
    scores = {d["name"]: float("nan") if d.get("demo_score") is None else float(d["demo_score"]) for d in demos}
    sections.append(html.demo_table(demos, labels, agreement(scores, labels)))
    title = f"S2I report: {Path(str(run.summary.get('input', run.run_dir))).name}"
    return html.page(title, sections, run.notes)


def write_report(run_dir: Path, dataset: Path | None = None) -> Path:
    """Render the report of the run folder ``run_dir`` into ``run_dir/report/index.html``.

    Args:
        dataset: read the output dataset here instead of at ``summary["output"]`` (``s2i run``
            renders the report before dataset and run folder are moved into place together).

    Returns:
        The path of the HTML file (written atomically: a reader never sees half a page).

    Raises:
        DataError: ``run_dir`` has no valid summary.json.
    """
    run_dir = Path(run_dir)
    run = load_run(run_dir)
    run.dataset = None if dataset is None else Path(dataset)
    page = render(run)
    out_dir = run_dir / "report"
    out_dir.mkdir(exist_ok=True)
    out = out_dir / "index.html"
    with atomic_path(out) as tmp:
        tmp.write_text(page, encoding="utf-8")
    return out


__all__ = ["write_report", "render"]
