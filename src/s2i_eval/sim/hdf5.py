"""Write generated demos as a robomimic MH-style HDF5 file, plus a separate ground-truth file.

Dataset (``OUT.hdf5``), the layout of robomimic's MH releases::

    data                       attrs: total (int, sum of num_samples), env_args (JSON: env_name,
                               type=1 (robosuite), env_kwargs), s2i_generator (JSON: task, seed, ...)
    data/demo_<ID>             attrs: num_samples, model_file (MJCF of the episode)
        states                 (T, Ds) float64  env.sim.get_state().flatten() before each action
        actions                (T, 7)  float64  OSC_POSE delta actions in [-1, 1]
        rewards                (T,)    float64  sparse task reward after each action
        dones                  (T,)    int64    1 where solved after the action, and at the end
        obs/<key>, next_obs/<key>               robot0_eef_pos (T,3), robot0_eef_quat (T,4),
                               robot0_eef_quat_site, robot0_gripper_qpos (T,2), robot0_gripper_qvel,
                               robot0_joint_pos/_cos/_sin/_vel/_acc (T,7), object (T,Do), and
                               robosuite's per-object keys (e.g. cube_pos); with --images also
                               agentview_image, robot0_eye_in_hand_image (T,84,84,3) uint8, upright
        camera_extrinsics/<cam> (T, 4, 4) float32, with --images: world -> camera (OpenCV axes)
    mask/better, okay, worse, better_okay, better_worse, okay_worse   byte strings of demo names
    cameras/<cam>              with --images; attrs: intrinsics (3,3) (pixels, OpenCV, upright
                               image), height, width, fovy_deg; project with
                               :func:`s2i_eval.sim.cameras.project_points`

Ground truth (``OUT.gt.hdf5``; the selection code never reads it)::

    /                          attrs: task, seed, kinds (JSON list: code -> name), phases (JSON
                               list: index -> expert phase name), levels (JSON), operators (JSON
                               list of the operator profiles), low_fraction (default threshold)
    /<demo name>               attrs: level, operator_id (-1 for pure expert), operator_name,
                               demo_id, attempts (tries including discarded ones), regressions
        flags                  (T,) bool   step perturbed by an operator mistake (incl. recovery)
        kinds                  (T,) int8   mistake kind code per step, 0 = none
        phase                  (T,) int8   expert phase index per step
        phase_boundaries       (P+1,) int64 offsets of the runs of equal phase, 0 .. T
        phase_sequence         (P,) int8   phase index of each run (phases can repeat on retries)
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping, Sequence

import h5py
import numpy as np

from s2i.errors import ConfigError, DataError
from s2i_eval.sim.families import LEVELS
from s2i_eval.sim.family_a import KINDS
from s2i_eval.sim.rollout import EpisodeRecord

#: A segment is low quality when more than this share of its steps is flagged.
LOW_FRACTION = 0.2
#: MH ships these unions of levels as extra filter keys.
MASK_UNIONS = (("better", "okay"), ("better", "worse"), ("okay", "worse"))


def ground_truth_path(out: Path) -> Path:
    """``OUT.hdf5`` -> ``OUT.gt.hdf5`` (beside the dataset)."""
    out = Path(out)
    return out.with_name(out.stem + ".gt.hdf5")


def phase_runs(phase: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(P+1,) offsets and (P,) values of the runs of equal values in a (T,) array."""
    phase = np.asarray(phase)
    starts = np.flatnonzero(np.r_[True, phase[1:] != phase[:-1]])
    return np.r_[starts, len(phase)].astype(np.int64), phase[starts].astype(np.int8)


class MHWriter:
    """Streams demos into an open dataset file and its ground-truth file (both temporary paths).

    Demos may arrive in any order (workers finish out of order); names sort naturally on read.
    """

    def __init__(self, path: Path, gt_path: Path, env_args: Mapping[str, Any], gt_attrs: Mapping[str, Any]) -> None:
        self.f = h5py.File(path, "w")
        self.gt = h5py.File(gt_path, "w")
        self.data = self.f.create_group("data")
        self.data.attrs["env_args"] = json.dumps(env_args)
        for k, v in gt_attrs.items():
            self.gt.attrs[k] = v if isinstance(v, (int, float, str)) else json.dumps(v)
        self.total = 0
        self.levels: dict[str, list[str]] = {lv: [] for lv in LEVELS}

    def add(self, name: str, rec: EpisodeRecord, level: str, truth_attrs: Mapping[str, Any]) -> None:
        """Write one demo and its ground truth."""
        g = self.data.create_group(name)
        g.attrs["num_samples"] = rec.length
        g.attrs["model_file"] = rec.model_file
        g.create_dataset("states", data=rec.states)
        g.create_dataset("actions", data=rec.actions)
        g.create_dataset("rewards", data=rec.rewards)
        g.create_dataset("dones", data=rec.dones)
        for grp, src in (("obs", rec.obs), ("next_obs", rec.next_obs)):
            og = g.create_group(grp)
            for k, v in src.items():
                # Images compress well and dominate the file size; lzf is fast enough for 2 cores.
                og.create_dataset(k, data=v, compression="lzf" if v.dtype == np.uint8 else None)
        if rec.camera_extrinsics:
            cg = g.create_group("camera_extrinsics")
            for cam, m in rec.camera_extrinsics.items():
                cg.create_dataset(cam, data=m)
        self.total += rec.length
        if level in self.levels:
            self.levels[level].append(name)
        t = self.gt.create_group(name)
        t.create_dataset("flags", data=rec.flags.astype(bool))
        t.create_dataset("kinds", data=rec.kinds.astype(np.int8))
        t.create_dataset("phase", data=rec.phase.astype(np.int8))
        bounds, seq = phase_runs(rec.phase)
        t.create_dataset("phase_boundaries", data=bounds)
        t.create_dataset("phase_sequence", data=seq)
        t.attrs["level"] = level
        for k, v in truth_attrs.items():
            t.attrs[k] = v

    def add_cameras(self, cameras: Mapping[str, Mapping[str, Any]]) -> None:
        cg = self.f.create_group("cameras")
        for cam, attrs in cameras.items():
            g = cg.create_group(cam)
            for k, v in attrs.items():
                g.attrs[k] = v

    def close(self, generator_attrs: Mapping[str, Any], masks: bool = True) -> None:
        """Write the totals and filter keys, then close both files."""
        self.data.attrs["total"] = self.total
        self.data.attrs["s2i_generator"] = json.dumps(dict(generator_attrs), default=str)
        if masks:
            m = self.f.create_group("mask")
            groups = {lv: sorted(names, key=_demo_key) for lv, names in self.levels.items()}
            for a, b in MASK_UNIONS:
                groups[f"{a}_{b}"] = sorted(groups[a] + groups[b], key=_demo_key)
            for k, names in groups.items():
                m.create_dataset(k, data=np.array(names, dtype="S"))
        self.f.close()
        self.gt.close()

    def abort(self) -> None:
        for f in (self.f, self.gt):
            if f.id.valid:
                f.close()


def _demo_key(name: str) -> tuple[str, int]:
    head, _, tail = name.rpartition("_")
    return (head, int(tail)) if tail.isdigit() else (name, -1)


# --- reading the ground truth -------------------------------------------------------------------


@dataclass(frozen=True)
class DemoTruth:
    """Ground truth of one demo; arrays over its T steps (see the module docstring)."""

    name: str
    flags: np.ndarray
    kinds: np.ndarray
    phase: np.ndarray
    phase_boundaries: np.ndarray
    phase_sequence: np.ndarray
    level: str
    operator_id: int
    attrs: Mapping[str, Any]

    @property
    def length(self) -> int:
        return int(self.flags.shape[0])


@dataclass(frozen=True)
class GroundTruth:
    """All demos' ground truth: ``demos[name]``; ``kinds``/``phases`` name the codes."""

    demos: Mapping[str, DemoTruth]
    kinds: tuple[str, ...]
    phases: tuple[str, ...]
    attrs: Mapping[str, Any]

    def __getitem__(self, name: str) -> DemoTruth:
        if name not in self.demos:
            raise DataError(f"no ground truth for {name!r}; the file holds e.g. {', '.join(list(self.demos)[:3])}")
        return self.demos[name]


def load_ground_truth(path: Path | str) -> GroundTruth:
    """Read an ``OUT.gt.hdf5`` file whole (it is small: a few bytes per step)."""
    path = Path(path)
    if not path.is_file():
        raise DataError(f"{path}: no ground-truth file; `s2i sim generate` writes it beside the dataset as NAME.gt.hdf5")
    with h5py.File(path, "r") as f:
        attrs = {k: _decode(v) for k, v in f.attrs.items()}
        demos = {}
        for name, g in f.items():
            a = {k: _decode(v) for k, v in g.attrs.items()}
            demos[name] = DemoTruth(
                name=name,
                flags=g["flags"][()].astype(bool),
                kinds=g["kinds"][()],
                phase=g["phase"][()],
                phase_boundaries=g["phase_boundaries"][()],
                phase_sequence=g["phase_sequence"][()],
                level=str(a.get("level", "")),
                operator_id=int(a.get("operator_id", -1)),
                attrs=a,
            )
    demos = dict(sorted(demos.items(), key=lambda kv: _demo_key(kv[0])))
    return GroundTruth(demos, tuple(attrs.get("kinds", KINDS)), tuple(attrs.get("phases", ())), attrs)


def _decode(v: Any) -> Any:
    if isinstance(v, bytes):
        v = v.decode()
    if isinstance(v, str) and v[:1] in "[{":
        try:
            return json.loads(v)
        except json.JSONDecodeError:
            return v
    return v.item() if isinstance(v, np.generic) else v


def flagged_fraction(
    gt: GroundTruth | Path | str, demo_name: str, boundaries: Sequence[int] | np.ndarray
) -> np.ndarray:
    """(S,) float, the share of flagged steps (an operator mistake acted there, or the arm was
    recovering from one) in each segment ``[b_i, b_{i+1})`` of ``demo_name``.

    Args:
        gt: a loaded :class:`GroundTruth` or the path of an ``.gt.hdf5`` file.
        demo_name: e.g. ``demo_7``.
        boundaries: (S+1,) offsets ``0 = b_0 < ... < b_S = T`` (an s2i Annotation's boundaries).
    """
    truth = (gt if isinstance(gt, GroundTruth) else load_ground_truth(gt))[demo_name]
    b = np.asarray(boundaries, dtype=np.int64)
    if b.ndim != 1 or len(b) < 2 or b[0] != 0 or b[-1] != truth.length or np.any(np.diff(b) <= 0):
        raise DataError(
            f"{demo_name}: boundaries must increase strictly from 0 to the demo's length {truth.length}, "
            f"got {b.tolist()[:6]}{'...' if len(b) > 6 else ''}"
        )
    return np.add.reduceat(truth.flags.astype(np.int64), b[:-1]) / np.diff(b)


def segment_ground_truth(
    gt: GroundTruth | Path | str,
    demo_name: str,
    boundaries: Sequence[int] | np.ndarray,
    low_fraction: float = LOW_FRACTION,
) -> np.ndarray:
    """(S,) bool, True where segment ``[b_i, b_{i+1})`` of ``demo_name`` is low quality: more than
    ``low_fraction`` (in [0, 1)) of its steps are flagged (:func:`flagged_fraction`)."""
    if not 0.0 <= low_fraction < 1.0:
        raise ConfigError(f"low_fraction must be in [0, 1), got {low_fraction}")
    return flagged_fraction(gt, demo_name, boundaries) > low_fraction
