"""The report's figures, drawn with matplotlib's object API (no pyplot global state) into PNG bytes."""

from __future__ import annotations

import io
from collections.abc import Sequence

import numpy as np

from s2i.episode import HIGH, LOW
from s2i.errors import MissingDependencyError
from s2i.report.run import LowSegment, Representations

COLORS = {HIGH: "#2a9d8f", LOW: "#e76f51", -1: "#b0b0b0"}
QUALITY_NAMES = {HIGH: "high", LOW: "low", -1: "unlabeled"}
KIND_STYLE = {  # t-SNE: (label, color, marker, size, z-order)
    "positive": ("positive (augmented)", "#4c78a8", "o", 6, 1),
    "negative": ("negative (augmented)", "#f58518", "x", 8, 1),
    "mixed_high": ("mixed, labeled high", COLORS[HIGH], "o", 14, 2),
    "mixed_low": ("mixed, labeled low", COLORS[LOW], "o", 14, 2),
    "mixed": ("mixed, unlabeled", COLORS[-1], "o", 14, 2),
    "expert": ("expert", "#111111", "*", 60, 3),
    "user_high": ("labeled high by you", "#111111", "P", 50, 3),
    "user_low": ("labeled low by you", "#b2182b", "X", 50, 3),
}
#: Kinds of the labeled set drawn as another kind: the views of a person's labels.
KIND_AS = {"user_high_view": "positive", "user_low_view": "negative"}
DPI = 100


def plain(text: object) -> str:
    """``text`` as matplotlib shows it literally: a ``$`` would start mathtext (``demo_$x$``,
    ``cost_$5``), which draws something else or fails to parse."""
    return str(text).replace("$", r"\$")


def _figure(width_in: float, height_in: float):
    try:
        from matplotlib.figure import Figure
    except ImportError as exc:  # pragma: no cover - depends on the environment
        raise MissingDependencyError("the report needs matplotlib and scikit-learn: pip install 's2i[report]'") from exc
    return Figure(figsize=(width_in, height_in), dpi=DPI)


def png(fig) -> bytes:
    """Render ``fig`` to PNG bytes."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    FigureCanvasAgg(fig)
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=DPI)
    return buf.getvalue()


def timeline(demos: Sequence[dict]) -> bytes:
    """One bar per demo, its segments side by side in demo time, colored by quality.

    Args:
        demos: summary demo entries (``name``, ``length``, ``segments`` with start/stop/quality).
    """
    n = len(demos)
    fig = _figure(11, 1.2 + 0.28 * n)
    ax = fig.add_subplot()
    for row, demo in enumerate(demos):
        segs = demo["segments"]
        spans = [(s["start"], s["stop"] - s["start"]) for s in segs]
        colors = [COLORS.get(int(s["quality"]), COLORS[-1]) for s in segs]
        ax.broken_barh(spans, (row - 0.38, 0.76), facecolors=colors, edgecolors="white", linewidth=0.8)
        user = [span for span, s in zip(spans, segs) if s.get("source") == "user"]
        if user:  # a person's label, not the vote: outlined and hatched
            ax.broken_barh(user, (row - 0.38, 0.76), facecolors="none", edgecolors="black", linewidth=1.2, hatch="//")
    ax.set_yticks(range(n), [plain(d["name"]) for d in demos], fontsize=8)
    ax.set_ylim(n - 0.5, -0.5)
    ax.set_xlim(0, max([d["length"] for d in demos] + [1]))
    ax.set_xlabel("step")
    handles = [_patch(COLORS[q], QUALITY_NAMES[q]) for q in (HIGH, LOW, -1)]
    if any(s.get("source") == "user" for d in demos for s in d["segments"]):
        from matplotlib.patches import Patch

        handles.append(Patch(facecolor="white", edgecolor="black", hatch="//", label="labeled by you"))
    ax.legend(
        handles=handles,
        loc="upper center",
        bbox_to_anchor=(0.5, 1.0),
        ncol=len(handles),
        frameon=False,
        fontsize=8,
        borderaxespad=-1.6,
    )
    ax.spines[["top", "right"]].set_visible(False)
    fig.tight_layout()
    return png(fig)


def _patch(color: str, label: str):
    from matplotlib.patches import Patch

    return Patch(facecolor=color, label=label)


def paths(segments: Sequence[LowSegment], columns: int = 3) -> bytes:
    """3D end-effector paths of low-quality segments: every step before, the kept steps after."""
    rows = -(-len(segments) // columns)
    fig = _figure(4.0 * columns, 3.6 * rows + 0.9)
    for k, seg in enumerate(segments):
        ax = fig.add_subplot(rows, columns, k + 1, projection="3d")
        p = seg.path
        ax.plot(p[:, 0], p[:, 1], p[:, 2], color="#999999", lw=1.0, marker=".", ms=3, label="before (all steps)")
        q = p[seg.kept]
        ax.plot(q[:, 0], q[:, 1], q[:, 2], color=COLORS[LOW], lw=2.0, marker="o", ms=4, label="after (kept steps)")
        ax.scatter(*p[0], color="black", s=20, marker="^", label="start")
        score = "" if np.isnan(seg.score) else f", score {seg.score:.2f}"
        ax.set_title(
            f"{plain(seg.demo)} seg {seg.index} [{seg.start}, {seg.stop}){score}\n"
            f"{int(seg.kept.sum())}/{len(seg.kept)} steps kept",
            fontsize=8,
        )
        ax.tick_params(labelsize=6)
        # True proportions: a detour that looks small must be small.
        ext = np.ptp(p, axis=0)
        ax.set_box_aspect(np.maximum(ext, 0.15 * max(ext.max(), 1e-9)))  # flat paths stay readable
        if k == 0:
            fig.legend(*ax.get_legend_handles_labels(), loc="upper center", ncol=3, frameon=False, fontsize=9)
    # Room above the first row for the shared legend and the subplot titles.
    fig.subplots_adjust(left=0.02, right=0.98, bottom=0.03, top=1 - 0.9 / fig.get_figheight(), wspace=0.1, hspace=0.35)
    return png(fig)


def tsne(
    reps: Representations, mixed_quality: dict[tuple[str, int], int], seed: int = 0, max_per_kind: int = 400
) -> bytes:
    """2-D t-SNE of segment representations: expert, positive, negative and mixed segments.

    Args:
        reps: all representations of the run.
        mixed_quality: (demo, segment index) -> quality, to color mixed segments by their label.
        seed: subsampling and t-SNE seed (the same run gives the same picture).
        max_per_kind: at most this many points per group: t-SNE is quadratic-ish in points, and
            thousands of augmentations would otherwise drown the mixed segments.
    """
    try:
        from sklearn.manifold import TSNE
    except ImportError as exc:  # pragma: no cover - depends on the environment
        raise MissingDependencyError("the report needs scikit-learn: pip install 's2i[report]'") from exc
    groups = np.array([_group(k, e, s, mixed_quality) for k, e, s in zip(reps.kind, reps.episode, reps.segment)])
    rng = np.random.default_rng(seed)
    idx = []
    for g in KIND_STYLE:
        members = np.flatnonzero(groups == g)
        idx.append(
            members if len(members) <= max_per_kind else np.sort(rng.choice(members, max_per_kind, replace=False))
        )
    sel = np.concatenate(idx)
    z = reps.z[sel].astype(np.float64)
    fig = _figure(8, 6.5)
    ax = fig.add_subplot()
    if len(sel) >= 5:
        perplexity = float(min(30.0, (len(sel) - 1) / 3))
        from threadpoolctl import threadpool_limits  # installed with scikit-learn

        # One thread: t-SNE's OpenMP threads spin against each other on small, shared machines,
        # and one core is enough for a few thousand points.
        with threadpool_limits(limits=1):
            xy = TSNE(n_components=2, perplexity=perplexity, init="pca", random_state=seed).fit_transform(z)
        for g, (label, color, marker, size, zorder) in KIND_STYLE.items():
            m = groups[sel] == g
            if m.any():
                ax.scatter(
                    xy[m, 0],
                    xy[m, 1],
                    s=size,
                    c=color,
                    marker=marker,
                    label=f"{label} ({int(m.sum())})",
                    zorder=zorder,
                    alpha=0.85,
                    linewidths=0.8 if marker == "x" else 0,
                )
        ax.legend(fontsize=8, markerscale=1.5, loc="best")
    else:
        ax.text(0.5, 0.5, "too few representations for t-SNE", ha="center", va="center", transform=ax.transAxes)
    ax.set_xticks([])
    ax.set_yticks([])
    ax.set_title("t-SNE of segment representations", fontsize=10)
    fig.tight_layout()
    return png(fig)


def _group(kind: str, episode: str, segment: int, mixed_quality: dict[tuple[str, int], int]) -> str:
    if kind != "mixed":
        kind = KIND_AS.get(kind, kind)
        return kind if kind in KIND_STYLE else "mixed"
    q = mixed_quality.get((str(episode), int(segment)), -1)
    return {HIGH: "mixed_high", LOW: "mixed_low"}.get(q, "mixed")


__all__ = ["timeline", "paths", "tsne", "png", "COLORS"]
