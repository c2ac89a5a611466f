"""Decoding camera frames from the video files of LeRobot datasets, through PyAV.

LeRobot v3.0 stores many episodes back to back in one MP4 per camera; an episode's frames are
the ones whose timestamps fall in ``[from_timestamp, to_timestamp)``. v2.1 stores one MP4 per
episode. Frames are matched by timestamp with half a frame period of tolerance, as LeRobot does,
because container timestamps are rounded to the stream's time base.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from s2i.errors import DataError, MissingDependencyError


def _av():
    try:
        import av
    except ImportError as exc:  # pragma: no cover - depends on the environment
        raise MissingDependencyError(
            "decoding LeRobot video features needs PyAV: pip install 's2i[lerobot]' (or pass no image keys)"
        ) from exc
    return av


def decode_frames(path: Path, start_s: float, num_frames: int, fps: float) -> np.ndarray:
    """Decode ``num_frames`` consecutive frames starting at ``start_s`` seconds.

    Args:
        path: an MP4 (any codec FFmpeg decodes: AV1, H.264, ...).
        start_s: timestamp of the first frame wanted.
        num_frames: frames to return.
        fps: the dataset's frame rate (sets the matching tolerance).

    Returns:
        (num_frames, H, W, 3) uint8 RGB frames.

    Raises:
        DataError: the file is missing, cannot be decoded, or ends before ``num_frames`` frames.
    """
    av = _av()
    path = Path(path)
    if not path.is_file():
        raise DataError(f"video file {path} is missing")
    tol = 0.5 / fps
    frames: list[np.ndarray] = []
    try:
        with av.open(str(path)) as container:
            stream = container.streams.video[0]
            # Seek to the keyframe at or before start_s; decoding then runs forward from there.
            if start_s > 0 and stream.time_base is not None:
                container.seek(int(start_s / stream.time_base), stream=stream, backward=True, any_frame=False)
            for frame in container.decode(stream):
                t = float(frame.pts * stream.time_base) if frame.pts is not None else None
                if t is not None and t < start_s - tol:
                    continue
                frames.append(frame.to_ndarray(format="rgb24"))
                if len(frames) == num_frames:
                    break
    except av.error.FFmpegError as exc:
        raise DataError(f"cannot decode video {path}: {exc}") from exc
    if len(frames) < num_frames:
        raise DataError(
            f"video {path} holds {len(frames)} frames from {start_s:.3f} s, the episode needs {num_frames}; "
            "the dataset's videos and parquet data disagree"
        )
    return np.stack(frames)


def encode_frames(path: Path, frames: np.ndarray, fps: int, codec: str = "mpeg4") -> None:
    """Encode (T, H, W, 3) uint8 frames into an MP4 (used by tests and fixtures).

    ``mpeg4`` encodes fast everywhere; LeRobot itself writes AV1 (``libsvtav1``), which decodes
    the same way.
    """
    av = _av()
    frames = np.asarray(frames, dtype=np.uint8)
    with av.open(str(path), mode="w") as container:
        stream = container.add_stream(codec, rate=fps)
        stream.width, stream.height = frames.shape[2], frames.shape[1]
        stream.pix_fmt = "yuv420p"
        stream.bit_rate = 8_000_000  # near-lossless at test sizes, so decoded frames match closely
        for img in frames:
            for packet in stream.encode(av.VideoFrame.from_ndarray(img, format="rgb24")):
                container.mux(packet)
        for packet in stream.encode():
            container.mux(packet)


__all__ = ["decode_frames", "encode_frames"]
