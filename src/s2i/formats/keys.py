"""Key specs: telling s2i which stored arrays hold the end-effector pose and the gripper.

Datasets name things differently (robomimic ``robot0_eef_pos``, LeRobot one packed
``observation.state`` vector, a low-cost arm with only joint positions), so every field of a
:class:`~s2i.episode.KeyMap` is a *key spec*, parsed by :func:`parse_key`:

``name``
    the whole array stored under ``name`` (T, D).
``name[i]``
    one column, kept two-dimensional: (T, 1).
``name[a:b]`` / ``name[a:b:s]``
    a slice of the last axis (Python semantics, negative ends allowed): ``observation.state[0:3]``.
``name[i,j,k]``
    listed columns, by index or by dimension name where the format stores names (LeRobot's
    ``features[...]["names"]``): ``observation.state[x,y,z]``.
``fk(joints, model, frame[, deg])``
    forward kinematics: ``joints`` is itself a key spec holding joint positions (T, J) (radians,
    or degrees with the ``deg`` flag), ``model`` a URDF or MJCF file, ``frame`` the site or body
    whose pose is the end effector. Used as ``eef_pos`` it gives positions; used as ``eef_quat``
    (or when ``eef_quat`` names no stored key) it gives that frame's orientation.
    Example: ``fk(observation.state[0:5], so100.xml, gripper, deg)``. The model path may not
    contain commas; a relative path is resolved from the working directory.

Names may contain dots and slashes (``observation.images.top``, ``obs/robot0_eef_pos``) but not
brackets. :func:`load_pose` applies one KeyMap to one episode's arrays, the same way for every
format that supports specs.
"""

from __future__ import annotations

import re
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

import numpy as np

from s2i.episode import KeyMap
from s2i.errors import ConfigError, DataError

#: Index part of a spec: None (whole array), a slice, or listed columns (ints or dimension names).
Index = slice | tuple[int | str, ...] | None

_PLAIN = re.compile(r"^\s*(?P<name>[^\[\]()]+?)\s*(?:\[(?P<index>[^\[\]]*)\])?\s*$")
_FK = re.compile(r"^\s*fk\s*\((?P<args>.*)\)\s*$", re.DOTALL)
SYNTAX_HELP = "key spec syntax: name, name[i], name[a:b], name[x,y,z] or fk(joints, model.xml, frame[, deg])"


@dataclass(frozen=True)
class KeySpec:
    """A stored array, optionally restricted to some columns of its last axis."""

    name: str
    index: Index = None

    def __str__(self) -> str:
        if self.index is None:
            return self.name
        if isinstance(self.index, slice):
            s = self.index
            parts = ["" if v is None else str(v) for v in (s.start, s.stop)]
            return f"{self.name}[{':'.join(parts)}{'' if s.step is None else f':{s.step}'}]"
        return f"{self.name}[{','.join(map(str, self.index))}]"


@dataclass(frozen=True)
class FKSpec:
    """End-effector pose computed from joint positions through a robot description."""

    joints: KeySpec
    model: Path
    frame: str
    degrees: bool = False


def parse_key(spec: str) -> KeySpec | FKSpec:
    """Parse a key spec (syntax in this module's docstring).

    Raises:
        ConfigError: the spec is malformed, e.g. ``state[0:3`` or ``fk(state)``.
    """
    if not isinstance(spec, str) or not spec.strip():
        raise ConfigError(f"empty key spec; {SYNTAX_HELP}")
    fk = _FK.match(spec)
    if fk:
        args = [a.strip() for a in fk.group("args").split(",")]
        # The joint spec may itself list columns (``state[0,1,2]``): re-join what the split broke.
        while args and "[" in args[0] and "]" not in args[0] and len(args) > 1:
            args[0:2] = [f"{args[0]},{args[1]}"]
        if len(args) not in (3, 4) or not all(args[:3]):
            raise ConfigError(f"fk spec {spec!r} needs fk(joints, model, frame[, deg]); {SYNTAX_HELP}")
        if len(args) == 4 and args[3] not in ("deg", "rad"):
            raise ConfigError(f"fk spec {spec!r}: the 4th argument must be 'deg' or 'rad', got {args[3]!r}")
        joints = parse_key(args[0])
        if isinstance(joints, FKSpec):
            raise ConfigError(f"fk spec {spec!r}: the joints must be a stored key, not another fk(...)")
        return FKSpec(joints, Path(args[1]).expanduser(), args[2], degrees=len(args) == 4 and args[3] == "deg")
    m = _PLAIN.match(spec)
    if not m:
        raise ConfigError(f"cannot parse key spec {spec!r}; {SYNTAX_HELP}")
    name, raw = m.group("name"), m.group("index")
    if raw is None:
        return KeySpec(name)
    return KeySpec(name, _parse_index(raw.strip(), spec))


def _parse_index(raw: str, spec: str) -> slice | tuple[int | str, ...]:
    if not raw:
        raise ConfigError(f"empty index in key spec {spec!r}; {SYNTAX_HELP}")
    if ":" in raw:
        parts = [p.strip() for p in raw.split(":")]
        if len(parts) > 3:
            raise ConfigError(f"bad slice in key spec {spec!r}; {SYNTAX_HELP}")
        try:
            return slice(*(int(p) if p else None for p in parts))
        except ValueError:
            raise ConfigError(f"slice bounds in key spec {spec!r} must be integers; {SYNTAX_HELP}") from None
    items: list[int | str] = []
    for p in (p.strip() for p in raw.split(",")):
        if not p:
            raise ConfigError(f"empty column in key spec {spec!r}; {SYNTAX_HELP}")
        items.append(int(p) if re.fullmatch(r"-?\d+", p) else p)
    return tuple(items)


def select(array: np.ndarray, spec: KeySpec, dim_names: Sequence[str] | None = None, where: str = "") -> np.ndarray:
    """Apply ``spec``'s index to ``array`` (T, D) -> (T, K); a (T,) array counts as (T, 1).

    Raises:
        DataError: an index is out of range or a dimension name is unknown.
    """
    a = np.asarray(array)
    if spec.index is None:
        return a
    if a.ndim == 1:
        a = a[:, None]
    if a.ndim != 2:
        raise DataError(f"{where}: {spec.name} has shape {a.shape}; columns can only be selected from (T, D) arrays")
    d = a.shape[1]
    if isinstance(spec.index, slice):
        cols = np.arange(d)[spec.index]
    else:
        cols_list = []
        for item in spec.index:
            if isinstance(item, str):
                if not dim_names or item not in dim_names:
                    known = f"its dimension names are {list(dim_names)}" if dim_names else "it has no dimension names"
                    raise DataError(f"{where}: {spec.name} has no dimension {item!r}; {known}")
                item = list(dim_names).index(item)
            if not -d <= item < d:
                raise DataError(f"{where}: column {item} of {spec.name} is out of range (it has {d} columns)")
            cols_list.append(item % d)
        cols = np.asarray(cols_list, dtype=np.int64)
    if cols.size == 0:
        raise DataError(f"{where}: {spec} selects no column ({spec.name} has {d})")
    return a[:, cols]


class ArraySource(Protocol):
    """One episode's stored arrays, as a format reader exposes them to :func:`load_pose`."""

    def keys(self) -> list[str]:
        """Names of the per-step arrays available."""

    def get(self, name: str) -> np.ndarray:
        """(T, ...) array stored under ``name`` (only called for names in :meth:`keys`)."""

    def dim_names(self, name: str) -> Sequence[str] | None:
        """Names of the last axis's columns, where the format stores them."""


def read_spec(source: ArraySource, spec: KeySpec | FKSpec, part: str, what: str, where: str) -> np.ndarray:
    """Read one spec from ``source``; ``part`` is ``"pos"`` or ``"quat"`` for :class:`FKSpec`.

    Raises:
        DataError: a key is missing (the message lists what is there and the spec syntax).
    """
    if isinstance(spec, FKSpec):
        from s2i.formats.kinematics import forward_kinematics  # mujoco is optional: import on use

        qpos = read_spec(source, spec.joints, "value", f"{what} joints", where)
        pos, quat = forward_kinematics(qpos, spec.model, spec.frame, degrees=spec.degrees)
        return pos if part == "pos" else quat
    if spec.name not in source.keys():
        flag = "--" + what.replace(" ", "-") + "-key"
        raise DataError(
            f"{where}: no key {spec.name!r} for the {what}; available: {', '.join(sorted(source.keys())) or 'none'}. "
            f"Name the right key with {flag} ({SYNTAX_HELP})"
        )
    return select(source.get(spec.name), spec, source.dim_names(spec.name), where)


def has_key(source: ArraySource, spec: KeySpec | FKSpec) -> bool:
    """True if ``spec`` can be read from ``source`` (for an fk spec: if its joint key exists)."""
    name = spec.joints.name if isinstance(spec, FKSpec) else spec.name
    return name in source.keys()


def load_pose(
    source: ArraySource, keys: KeyMap, where: str
) -> tuple[np.ndarray, np.ndarray | None, np.ndarray | None, dict[str, np.ndarray]]:
    """Apply ``keys`` to one episode.

    Returns:
        eef_pos (T, 3) float64; eef_quat (T, 4) float64 (x, y, z, w) or None; gripper (T, G)
        float64 or None; images ``{key: (T, H, W, 3) uint8}`` for every key in ``keys.images``.

    ``eef_pos`` is required. ``eef_quat`` and ``gripper`` are optional: a spec naming no stored key
    gives None, except that an fk ``eef_pos`` then also supplies the orientation, and except for
    a field in ``keys.required``, whose missing key is a :class:`DataError`.
    """
    pos_spec = parse_key(keys.eef_pos)
    eef_pos = read_spec(source, pos_spec, "pos", "eef pos", where).astype(np.float64)
    eef_quat = None
    if keys.eef_quat is not None:
        quat_spec = parse_key(keys.eef_quat)
        if has_key(source, quat_spec) or "eef_quat" in keys.required:
            eef_quat = read_spec(source, quat_spec, "quat", "eef quat", where).astype(np.float64)
        elif isinstance(pos_spec, FKSpec):
            eef_quat = read_spec(source, pos_spec, "quat", "eef quat", where)
    elif isinstance(pos_spec, FKSpec):
        eef_quat = read_spec(source, pos_spec, "quat", "eef quat", where)
    gripper = None
    if keys.gripper is not None:
        grip_spec = parse_key(keys.gripper)
        if has_key(source, grip_spec) or "gripper" in keys.required:
            gripper = read_spec(source, grip_spec, "value", "gripper", where).astype(np.float64)
            if gripper.ndim == 1:
                gripper = gripper[:, None]
    images = {}
    for key in keys.images:
        spec = parse_key(key)
        if not isinstance(spec, KeySpec) or spec.index is not None:
            raise ConfigError(f"image key {key!r} must name a stored camera array, without [..] or fk(..)")
        images[key] = np.asarray(read_spec(source, spec, "value", "image", where))
    return eef_pos, eef_quat, gripper, images


@dataclass
class DictSource:
    """An :class:`ArraySource` over already-loaded arrays (with optional lazy loaders).

    Attributes:
        arrays: name -> (T, ...) array, or a zero-argument callable that loads it on first use
            (camera frames are only decoded when a KeyMap asks for them).
        names: name -> dimension names of the last axis.
    """

    arrays: dict[str, np.ndarray | Callable[[], np.ndarray]]
    names: dict[str, Sequence[str] | None] | None = None

    def keys(self) -> list[str]:
        return list(self.arrays)

    def get(self, name: str) -> np.ndarray:
        value = self.arrays[name]
        if callable(value):
            value = self.arrays[name] = value()
        return np.asarray(value)

    def dim_names(self, name: str) -> Sequence[str] | None:
        return (self.names or {}).get(name)


__all__ = [
    "KeySpec",
    "FKSpec",
    "parse_key",
    "select",
    "ArraySource",
    "DictSource",
    "read_spec",
    "has_key",
    "load_pose",
    "SYNTAX_HELP",
]
