"""The review page's pictures of one segment, as PNG bytes (matplotlib, no display needed)."""

from __future__ import annotations

import io

import numpy as np

from s2i.episode import Episode
from s2i.segmentation import SegmentationConfig, segment_episode


def _png(fig) -> bytes:
    import matplotlib.pyplot as plt

    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=90)
    plt.close(fig)
    return buf.getvalue()


def _figure(width: float, height: float, **kw):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt.figure(figsize=(width, height), **kw)


def same_phase(experts: list[Episode], index: int | None, config: SegmentationConfig) -> list[np.ndarray]:
    """(L, 3) paths of the experts' segments of the same phase: the segment with the same index
    in each expert demo (the task's phases come in order), where it has one."""
    out = []
    for ep in experts:
        b = segment_episode(ep, config)
        if index is not None and index < len(b) - 1:
            out.append(np.asarray(ep.eef_pos[b[index] : b[index + 1]], dtype=np.float64))
    return out


def path_png(path: np.ndarray, references: list[np.ndarray]) -> bytes:
    """The segment's (L, 3) path in 3-D (start and end marked), beside the expert paths of its phase."""
    fig = _figure(4.6, 4.2)
    ax = fig.add_subplot(projection="3d")
    for i, ref in enumerate(references):
        ax.plot(*ref.T, color="0.6", lw=1.2, label="experts, same phase" if i == 0 else None)
    ax.plot(*path.T, color="tab:red", lw=2.4, label="this segment")
    ax.scatter(*path[0], color="tab:green", s=30, label="start")
    ax.scatter(*path[-1], color="black", s=30, label="end")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_zlabel("z (m)")
    ax.legend(loc="upper left", fontsize=7)
    fig.tight_layout()
    return _png(fig)


def profile_png(episode: Episode, start: int, stop: int) -> bytes:
    """Speed and gripper opening over the segment's steps, the rest of its demo faint."""
    pos = np.asarray(episode.eef_pos, dtype=np.float64)
    speed = np.concatenate([[0.0], np.linalg.norm(np.diff(pos, axis=0), axis=1)])
    if episode.gripper is not None:
        g = np.asarray(episode.gripper, dtype=np.float64).reshape(len(pos), -1)
        opening = g[:, 0] - g[:, -1] if g.shape[1] > 1 else g[:, 0]
    else:
        opening = np.asarray(episode.actions[:, -1], dtype=np.float64)
    t = np.arange(len(pos))
    fig = _figure(5.2, 3.4)
    ax1, ax2 = fig.subplots(2, 1, sharex=True)
    for ax, y, what in ((ax1, speed, "speed (m/step)"), (ax2, opening, "gripper opening")):
        ax.plot(t, y, color="0.75", lw=1)
        ax.plot(t[start:stop], y[start:stop], color="tab:blue", lw=2)
        ax.axvspan(start, stop - 1, color="tab:blue", alpha=0.08)
        ax.set_ylabel(what, fontsize=8)
    ax2.set_xlabel("step of the demo")
    fig.tight_layout()
    return _png(fig)


def frame_png(frame: np.ndarray) -> bytes:
    """One (H, W, 3) uint8 camera frame."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.image

    buf = io.BytesIO()
    matplotlib.image.imsave(buf, np.asarray(frame, dtype=np.uint8), format="png")
    return buf.getvalue()


__all__ = ["frame_png", "path_png", "profile_png", "same_phase"]
