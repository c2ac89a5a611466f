"""Action relabeling (section III-D) for absolute and relative actions, and whole-episode optimization.

**Absolute actions** (targets in world coordinates): the paper's rule, ``a~_t = a_{t'}`` with
``t' = min{t' >= t : t'+1 kept}``, applied to the position and orientation dimensions.

**Relative (delta) actions**, as used by robosuite's OSC controller and robomimic's BC-RNN: an
action commands a target relative to the current pose, ``p*_t = p_t + s_p a_t[pos]`` and
``R*_t = exp(s_r a_t[rot]) R_t`` (robosuite's OSC_POSE delta convention, ``s_p = 0.05`` m and
``s_r = 0.5`` rad at full scale). We convert every action to its absolute target, relabel the
targets with the paper's rule, and convert back against the *current* pose:
``a~_t[pos] = (p*_{t'} - p_t) / s_p`` and ``a~_t[rot] = log(R*_{t'} R_t^T) / s_r``. A step whose
successor is kept (t' = t) gets its own action back exactly. A relabeled target farther than one
full-scale step is scaled down along the same direction (for rotations, along the geodesic, i.e.
a slerp toward the next kept orientation), so every action stays inside [-1, 1] and keeps its
direction instead of being clipped per dimension by the controller.

The same targets (:func:`commanded_targets`) turn a relative-action dataset into an absolute one
(:func:`to_absolute_actions`), for policies trained on absolute actions such as Diffusion Policy.

Gripper dimensions are never relabeled: segments are cut at gripper changes, and moving a
grasp in time would change what the demo does.

**Relabeling modes** (``OptimizationConfig.relabel_mode``; chosen on the policy benchmark,
docs/results.md, "Policy benchmark, decisive grid: the account by component"):

* ``"speed"`` (default, :func:`relabel_actions_speed`): the direction of the rule above, but
  the magnitude is the operator's own local commanded speed (a moving median of the recorded
  action norms), never past the target and never above full scale. With the selector's labels
  it trained better BC-RNN policies than ``"target"`` on Lift-10, because a clean segment
  flagged low by mistake keeps nearly its recorded actions.
* ``"pace"``: ``"speed"``, except that a moved step is never slower than the operator's typical
  pace over the whole demo (the median of its recorded command lengths). A pause or a crawl far
  from the next kept waypoint then moves on at that pace, while a step near its target still
  stops on it; a clean segment flagged by mistake gets at most its demo's median pace, not the
  full-scale steps of ``"target"`` (``"speed"`` keeps a pause's steps at their recorded size,
  so the pause stays in the training data). On the selector's labels it tied with ``"speed"``.
* ``"target"``: the paper's rule above; a discarded step's action points at the next kept
  step's commanded target, at full scale when that target is farther than one step. Better on
  Lift-10 when the labels are right (the simulator's true labels), and ahead in the mean on
  Can-30 with the selector's labels, where the false alarms are segments it barely changes: the
  winner depends on the task and the labels.
* ``"resequence"``: the actions are those of ``"target"``; what changes is what is trained on:
  tau' alone, the kept steps in order (:func:`resequenced`), so each kept state's action leads
  to the next kept state and no training window walks through the discarded detour (the official
  release's Diffusion Policy sampler, expressed as data that robomimic's ``SequenceDataset``
  trains on unchanged). The pipeline's output carries it as the ``s2i_kept`` mask.
* ``"none"``: the kept mask only, actions as recorded.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from s2i.episode import Episode
from s2i.errors import ConfigError, DataError
from s2i.optimization import rotations as rot
from s2i.optimization.greedy import greedy_waypoints, relabel_sources

#: Accepted range of pos_scale / rot_scale (units per full-scale action).
MIN_SCALE, MAX_SCALE = 1e-6, 1e3
#: Values of ``OptimizationConfig.relabel_mode`` (see the module docstring).
RELABEL_MODES = ("target", "speed", "pace", "resequence", "none")


@dataclass(frozen=True)
class OptimizationConfig:
    """Options of trajectory optimization and action relabeling.

    Attributes:
        delta_theta: Algorithm 1's tolerance angle in degrees (paper: 75).
        action_type: ``"relative"``, ``"absolute"`` or ``"auto"`` (guessed per dataset with
            :func:`guess_action_type`).
        pos_dims: action dimensions of the position command.
        rot_dims: action dimensions of the orientation command (axis-angle for relative actions;
            any parameterization for absolute actions, which are copied); empty for none.
        gripper_dims: action dimensions of the gripper, kept as recorded.
        pos_scale: metres per unit of a relative position action (robosuite OSC: 0.05).
        rot_scale: radians per unit of a relative rotation action (robosuite OSC: 0.5).
        relabel_mode: how the discarded steps' actions are relabeled (see the module docstring):
            ``"speed"`` (default), ``"pace"``, ``"target"``, ``"resequence"``, or ``"none"`` (only
            the kept mask is computed, actions stay as recorded).
        speed_window: steps of the centred moving median of the operator's speed (``"speed"``,
            ``"pace"``).
        gripper_hold: if > 0, steps whose finger joints move by more than this (summed over
            joints, per step) are kept waypoints of tau', so the optimized path waits for a grasp
            or release as the demo did (0: the paper's Algorithm 1 on positions alone).
    """

    delta_theta: float = 75.0
    action_type: str = "auto"
    pos_dims: tuple[int, ...] = (0, 1, 2)
    rot_dims: tuple[int, ...] = (3, 4, 5)
    gripper_dims: tuple[int, ...] = (-1,)
    pos_scale: float = 0.05
    rot_scale: float = 0.5
    relabel_mode: str = "speed"
    speed_window: int = 5
    gripper_hold: float = 0.0

    # As ``SelectionConfig.BEFORE_ADDED``: relabeling was the paper's ``target`` rule before the
    # modes existed.
    BEFORE_ADDED: ClassVar[Mapping[str, Any]] = {"relabel_mode": "target"}
    # As ``SelectionConfig.REMOVED``: ``relabel=False`` was ``relabel_mode="none"`` written twice.
    REMOVED: ClassVar[Mapping[str, Any]] = {"relabel": True}

    def __post_init__(self) -> None:
        if self.relabel_mode not in RELABEL_MODES:
            raise ConfigError(f"relabel_mode must be one of {', '.join(RELABEL_MODES)}, got {self.relabel_mode!r}")
        if not (np.isfinite(self.gripper_hold) and self.gripper_hold >= 0):
            raise ConfigError(f"gripper_hold must be a finite number >= 0, got {self.gripper_hold}")
        if self.speed_window < 1:
            raise ConfigError(f"speed_window must be >= 1 step, got {self.speed_window}")
        if not 0.0 < self.delta_theta <= 180.0:
            raise ConfigError(f"delta_theta must be in (0, 180] degrees, got {self.delta_theta}")
        if self.action_type not in ("auto", "relative", "absolute"):
            raise ConfigError(f"action_type must be auto, relative or absolute, got {self.action_type!r}")
        if len(self.pos_dims) != 3:
            raise ConfigError(f"pos_dims must name 3 action dimensions, got {self.pos_dims}")
        # Actions are divided by the scales: a subnormal or infinite scale turns them into inf/NaN.
        for name in ("pos_scale", "rot_scale"):
            v = getattr(self, name)
            if not (np.isfinite(v) and MIN_SCALE <= v <= MAX_SCALE):
                raise ConfigError(f"{name} must be a finite number in [{MIN_SCALE:g}, {MAX_SCALE:g}], got {v}")

    def check_action_width(self, width: int, where: str) -> None:
        """Raise :class:`DataError` if (T, ``width``) actions lack the configured dimensions."""
        dims = {"position": self.pos_dims, "rotation": self.rot_dims, "gripper": self.gripper_dims}
        for what, ds in dims.items():
            if any(not -width <= d < width for d in ds):
                raise DataError(
                    f"{where}: actions have {width} dimension(s) but the {what} command is expected in dimensions "
                    f"{list(ds)} (robosuite OSC layout: x y z, rotation x y z, gripper); s2i needs at least "
                    f"{max(max(ds) + 1 for ds in dims.values() if ds)} action dimensions"
                )
        used = [d % width for ds in dims.values() for d in ds]
        if len(set(used)) != len(used):
            raise DataError(
                f"{where}: with {width} action dimensions the position {list(self.pos_dims)}, rotation "
                f"{list(self.rot_dims)} and gripper {list(self.gripper_dims)} dimensions overlap; "
                "s2i expects the robosuite OSC layout (x y z, rotation x y z, gripper)"
            )


def guess_action_type(actions: np.ndarray, eef_pos: np.ndarray, pos_dims: tuple[int, ...] = (0, 1, 2)) -> str:
    """``"absolute"`` if the position actions track the end-effector positions, else ``"relative"``.

    Args:
        actions: (T, Da); eef_pos: (T, 3).

    Absolute position targets sit within a few centimetres of the next position; delta actions
    are normalized commands unrelated to where the arm is.
    """
    a = actions[:-1, list(pos_dims)]
    gap = np.linalg.norm(a - eef_pos[1:], axis=1)
    return "absolute" if float(np.median(gap)) < 0.05 else "relative"


def _limit(v: np.ndarray, limit: float) -> np.ndarray:
    """Scale rows of (N, D) ``v`` down so that max |v_i| <= limit, keeping their direction."""
    peak = np.abs(v).max(axis=1, keepdims=True)
    return v * np.minimum(1.0, limit / np.maximum(peak, 1e-12))


def relabel_actions(
    actions: np.ndarray,
    eef_pos: np.ndarray,
    eef_quat: np.ndarray | None,
    sources: np.ndarray,
    action_type: str,
    config: OptimizationConfig = OptimizationConfig(),
) -> np.ndarray:
    """Relabel actions given each step's source step t' (see :func:`relabel_sources`).

    Args:
        actions: (T, Da) actions.
        eef_pos: (T, 3) end-effector positions.
        eef_quat: (T, 4) unit quaternions (x, y, z, w), or None (relative rotations then stay as
            recorded, since they cannot be re-targeted without the orientation).
        sources: (T,) int, t' for every step; ``t' = t`` leaves the step's action as recorded.
        action_type: ``"absolute"`` or ``"relative"``.

    Returns:
        (T, Da) relabeled actions; gripper dimensions unchanged.
    """
    src = np.asarray(sources)
    out = actions.copy()
    moved = np.flatnonzero(src != np.arange(len(src)))  # steps whose action changes
    if moved.size == 0:
        return out
    s = src[moved]
    pos, rdims = list(config.pos_dims), list(config.rot_dims)
    dims = pos + rdims
    if action_type == "absolute":
        out[np.ix_(moved, dims)] = actions[np.ix_(s, dims)]  # type: ignore[arg-type]  # numpy's ix_ stubs want one kind of index in all arguments; an index array beside a list is valid
        return out
    if action_type != "relative":
        raise ConfigError(f"action_type must be absolute or relative here, got {action_type!r}")
    target, q_target = commanded_targets(actions[s], eef_pos[s], None if eef_quat is None else eef_quat[s], config)
    out[np.ix_(moved, pos)] = _limit((target - eef_pos[moved]) / config.pos_scale, 1.0)  # type: ignore[arg-type]  # numpy's ix_ stubs want one kind of index in all arguments; an index array beside a list is valid
    if q_target is not None and eef_quat is not None:  # q_target is None without eef_quat
        delta = rot.to_rotvec(rot.multiply(q_target, rot.conjugate(rot.normalize(eef_quat[moved]))))
        out[np.ix_(moved, rdims)] = _limit(delta / config.rot_scale, 1.0)  # type: ignore[arg-type]  # numpy's ix_ stubs want one kind of index in all arguments; an index array beside a list is valid
    return out


def commanded_targets(
    actions: np.ndarray,
    eef_pos: np.ndarray,
    eef_quat: np.ndarray | None,
    config: OptimizationConfig = OptimizationConfig(),
) -> tuple[np.ndarray, np.ndarray | None]:
    """The absolute targets that relative actions command: ``p* = p + s_p a[pos]``, ``R* = exp(s_r a[rot]) R``.

    Args:
        actions: (N, Da) relative actions; eef_pos: (N, 3); eef_quat: (N, 4) (x, y, z, w) or None.

    Returns:
        (N, 3) target positions and (N, 4) target quaternions (None without ``eef_quat`` or rot_dims).
    """
    target = eef_pos + config.pos_scale * actions[:, list(config.pos_dims)]
    if not config.rot_dims or eef_quat is None:
        return target, None
    q = rot.from_rotvec(config.rot_scale * actions[:, list(config.rot_dims)])
    return target, rot.multiply(q, rot.normalize(eef_quat))


def to_absolute_actions(
    actions: np.ndarray,
    eef_pos: np.ndarray,
    eef_quat: np.ndarray,
    frame_offset: np.ndarray | None = None,
    config: OptimizationConfig = OptimizationConfig(),
) -> np.ndarray:
    """Relative (delta) actions -> absolute ones: target position and axis-angle target orientation.

    What robomimic's and Diffusion Policy's "abs" datasets hold, so that a policy trained on
    absolute actions and S2I's absolute-action relabeling (``a~_t = a_{t'}``) apply.

    Args:
        actions: (T, Da) relative actions; eef_pos: (T, 3); eef_quat: (T, 4) (x, y, z, w).
        frame_offset: (4,) quaternion C with ``R_control = R_obs C``, for datasets whose recorded
            end-effector orientation is not the controller's frame (robosuite 1.5's
            ``robot0_eef_quat`` is the hand body, turned 90 degrees about z from the grip site
            the OSC controller steers). None: the recorded orientation is the controller's.

    Returns:
        (T, Da) actions: target position in ``pos_dims``, target rotation vector in ``rot_dims``,
        gripper dimensions unchanged.
    """
    if not config.rot_dims:
        raise ConfigError("to_absolute_actions needs rot_dims: absolute actions carry a target orientation")
    target, q_target = commanded_targets(actions, eef_pos, eef_quat, config)
    if q_target is None:  # rot_dims are checked above: eef_quat was None
        raise ConfigError("to_absolute_actions needs eef_quat: absolute actions carry a target orientation")
    if frame_offset is not None:
        q_target = rot.multiply(q_target, rot.normalize(np.asarray(frame_offset, dtype=np.float64)))
    out = np.array(actions, dtype=np.float64)
    out[:, list(config.pos_dims)] = target
    out[:, list(config.rot_dims)] = rot.to_rotvec(q_target)
    return out


def relabel_segment(
    actions: np.ndarray,
    eef_pos: np.ndarray,
    eef_quat: np.ndarray | None,
    kept: np.ndarray,
    action_type: str,
    config: OptimizationConfig = OptimizationConfig(),
) -> np.ndarray:
    """Relabeled (L, Da) actions of one segment whose optimized path keeps the (K,) indices ``kept``."""
    return relabel_actions(actions, eef_pos, eef_quat, relabel_sources(kept, len(actions)), action_type, config)


def gripper_moving(gripper: np.ndarray | None, threshold: float) -> np.ndarray | None:
    """(T,) bool: the fingers move into or out of step t by more than ``threshold`` (sum over joints).

    While a grasp closes the arm waits and barely moves, so Algorithm 1, which sees positions
    only, drops those steps and relabeling would tell them to move on before the fingers hold.

    Args:
        gripper: (T, G) finger joint positions, or None (then None: nothing is held).
    """
    if gripper is None:
        return None
    step = np.abs(np.diff(np.asarray(gripper, dtype=np.float64), axis=0)).sum(axis=1) > threshold  # (T-1,)
    moving = np.zeros(len(gripper), dtype=bool)
    moving[:-1] |= step
    moving[1:] |= step
    return moving


def optimize_episode(
    episode: Episode,
    boundaries: np.ndarray,
    optimize: np.ndarray,
    config: OptimizationConfig = OptimizationConfig(),
    action_type: str | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Optimize the chosen segments of one episode (Algorithm 1 + relabeling).

    Args:
        episode: the demo.
        boundaries: (S+1,) segment offsets.
        optimize: (S,) bool, the segments to optimize (the low-quality ones, D_{s,-}).
        action_type: overrides ``config.action_type``; ``"auto"``/None guesses from the episode.

    Returns:
        ``(actions, kept)``: (T, Da) actions with the optimized segments relabeled (a copy), and
        (T,) bool, True on the optimized paths' waypoints and everywhere outside optimized segments.
    """
    optimize = np.asarray(optimize, dtype=bool)
    if len(optimize) != len(boundaries) - 1:
        raise DataError(f"{episode.name}: {len(optimize)} flags for {len(boundaries) - 1} segments")
    kind = action_type or config.action_type
    if kind == "auto":
        kind = guess_action_type(episode.actions, episode.eef_pos, config.pos_dims)
    kept = np.ones(episode.length, dtype=bool)
    sources = np.arange(episode.length)
    hold = gripper_moving(episode.gripper, config.gripper_hold) if config.gripper_hold > 0 else None
    for seg in np.flatnonzero(optimize):
        a, b = int(boundaries[seg]), int(boundaries[seg + 1])
        forced = None if hold is None else np.flatnonzero(hold[a:b])
        idx = greedy_waypoints(episode.eef_pos[a:b], config.delta_theta, forced=forced)
        kept[a:b] = False
        kept[a + idx] = True
        sources[a:b] = a + relabel_sources(idx, b - a)
    if config.relabel_mode == "none":
        return episode.actions.copy(), kept
    relabel = relabel_actions_speed if config.relabel_mode in ("speed", "pace") else relabel_actions
    actions = relabel(episode.actions, episode.eef_pos, episode.eef_quat, sources, kind, config)
    if not np.isfinite(actions).all():  # never write a NaN: refuse instead of passing it on to training
        bad = int(np.argwhere(~np.isfinite(actions))[0][0])
        raise DataError(
            f"{episode.name}: relabeling gave a non-finite action at step {bad}; check the pose keys and "
            "--pos-scale/--rot-scale, or leave this demo out with --demos"
        )
    return actions, kept


# --------------------------------------------------------------------------------------------
# Alternative relabeling modes: "speed", "pace" and "resequence"


def local_speed(values: np.ndarray, window: int, rows: np.ndarray | None = None) -> np.ndarray:
    """Centred moving median of (T,) ``values`` over ``window`` steps, clipped at the ends: (T,),
    or (R,) at the step indices ``rows`` only (the medians the relabeling reads)."""
    v = np.asarray(values, dtype=np.float64)
    at = np.arange(len(v)) if rows is None else np.asarray(rows)
    # (R, window) steps around each row, the ends repeated (an edge-padded sliding window)
    windows = v[np.clip(at[:, None] + (np.arange(window) - window // 2), 0, len(v) - 1)]
    # np.median's own rule, without its per-call overhead: the middle of a partition, or the mean
    # of the two middles for an even window.
    k = window // 2
    if window % 2:
        return np.partition(windows, k, axis=1)[:, k]
    part = np.partition(windows, (k - 1, k), axis=1)
    return (part[:, k - 1] + part[:, k]) / 2


def _pace(lengths: np.ndarray, moved: np.ndarray, config: OptimizationConfig) -> np.ndarray:
    """How far each moved step may go: (M,) local median of the (T,) command ``lengths``,
    raised to their median over the whole demo in mode ``"pace"``."""
    m = local_speed(lengths, config.speed_window, moved)
    return np.maximum(m, np.median(lengths)) if config.relabel_mode == "pace" else m


def _toward(delta: np.ndarray, speed: np.ndarray) -> np.ndarray:
    """Rows of (N, D) ``delta`` shortened to length ``min(|delta|, speed)`` (N,), same direction."""
    norm = np.linalg.norm(delta, axis=1)
    scale = np.where(norm > 1e-12, np.minimum(norm, speed) / np.maximum(norm, 1e-12), 0.0)
    return delta * scale[:, None]


def relabel_actions_speed(
    actions: np.ndarray,
    eef_pos: np.ndarray,
    eef_quat: np.ndarray | None,
    sources: np.ndarray,
    action_type: str,
    config: OptimizationConfig = OptimizationConfig(),
) -> np.ndarray:
    """Relabel toward the next kept waypoint at the operator's own speed (modes ``"speed"``, ``"pace"``).

    Each moved step t (``sources[t] != t``) heads where :func:`relabel_actions` points it (the
    target commanded at t', which leads into the next kept state), but moves only as far per
    step as the operator did around t: the command's length is ``min(distance to the target,
    m_t)`` with ``m_t`` the moving median (``config.speed_window`` steps) of the recorded
    command lengths; then scaled into [-1, 1] like every relabeled action. Relative actions:
    ``m_t`` is the median of ``|a[pos]|`` (and of ``|a[rot]|`` for the orientation). Absolute
    actions: the position target is ``p_t + min(|a_t'[pos] - p_t|, m_t) u`` with ``m_t`` the
    median of ``|a[pos] - p|``; orientations take the paper's rule (copied from t'), since an
    absolute orientation's parameterization is not known here. Mode ``"pace"`` raises ``m_t`` to
    the median command length over the whole demo (the same lengths, all T steps) wherever the
    local median is below it.

    Args and returns as :func:`relabel_actions`.
    """
    src = np.asarray(sources)
    out = actions.copy()
    moved = np.flatnonzero(src != np.arange(len(src)))
    if moved.size == 0:
        return out
    s = src[moved]
    pos, rdims = list(config.pos_dims), list(config.rot_dims)
    if action_type == "absolute":
        out[np.ix_(moved, rdims)] = actions[np.ix_(s, rdims)]  # type: ignore[arg-type]  # numpy's ix_ stubs want one kind of index in all arguments; an index array beside a list is valid
        m = _pace(np.linalg.norm(actions[:, pos] - eef_pos, axis=1), moved, config)
        out[np.ix_(moved, pos)] = eef_pos[moved] + _toward(actions[np.ix_(s, pos)] - eef_pos[moved], m)  # type: ignore[arg-type]  # numpy's ix_ stubs want one kind of index in all arguments; an index array beside a list is valid
        return out
    if action_type != "relative":
        raise ConfigError(f"action_type must be absolute or relative here, got {action_type!r}")
    target, q_target = commanded_targets(actions[s], eef_pos[s], None if eef_quat is None else eef_quat[s], config)
    m = _pace(np.linalg.norm(actions[:, pos], axis=1), moved, config)
    out[np.ix_(moved, pos)] = _limit(_toward((target - eef_pos[moved]) / config.pos_scale, m), 1.0)  # type: ignore[arg-type]  # numpy's ix_ stubs want one kind of index in all arguments; an index array beside a list is valid
    if q_target is not None and eef_quat is not None:  # q_target is None without eef_quat
        delta = rot.to_rotvec(rot.multiply(q_target, rot.conjugate(rot.normalize(eef_quat[moved]))))
        m_rot = _pace(np.linalg.norm(actions[:, rdims], axis=1), moved, config)
        out[np.ix_(moved, rdims)] = _limit(_toward(delta / config.rot_scale, m_rot), 1.0)  # type: ignore[arg-type]  # numpy's ix_ stubs want one kind of index in all arguments; an index array beside a list is valid
    return out


def resequenced(actions: np.ndarray, kept: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The re-sequenced copy of an optimized episode (mode ``"resequence"``): tau' alone.

    Args:
        actions: (T, Da) actions relabeled with the ``"target"`` rule (:func:`optimize_episode`).
        kept: (T,) bool, the optimized paths' waypoints (True outside optimized segments).

    Returns:
        ``(indices, actions)``: the (K,) kept step indices in order and their (K, Da) actions. A
        kept step k_i's relabeled action targets the command of step k_{i+1} - 1, the one that
        led into the next kept state k_{i+1}, so consecutive states of the copy are linked by
        their actions (exactly, when the recorded commands are tracked exactly).
    """
    kept = np.asarray(kept, dtype=bool)
    if kept.shape != (len(actions),):
        raise DataError(f"kept mask of shape {kept.shape} for {len(actions)} actions; give one flag per step")
    idx = np.flatnonzero(kept)
    return idx, actions[idx]
