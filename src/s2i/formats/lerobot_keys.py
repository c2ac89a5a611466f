"""Guessing key specs for a LeRobot dataset from its feature names.

LeRobot datasets pack the robot's state into one vector (``observation.state``) whose columns are
named in ``meta/info.json`` (``features[...]["names"]``). s2i needs the end-effector position
(and, if there is one, the orientation and the gripper) as key specs
(:mod:`s2i.formats.keys`); :func:`propose_key_specs` reads them off the names, e.g.
``observation.state[x,y,z]`` for columns named ``x, y, z``. The guesses are only proposals for
``s2i inspect`` to show; ``s2i`` never applies them on its own.

Rules, in order of preference (the first that matches wins for each field):

* end-effector position: three columns of one feature whose names differ only in a final (or
  first) axis letter ``x``/``y``/``z`` (``x, y, z``; ``eef_pos_x, ...``; ``x.pos, ...``), where
  the common part names no velocity, force, rotation, target or object; else a whole feature of
  shape (3,) named like ``eef_pos``/``ee_pos``/``tcp_pos``.
* orientation (quaternion, s2i's x y z w order): four columns ``qx, qy, qz, qw`` (or
  ``quat_x, ...``, ``quat.w``, ...), reordered by name; else a feature of shape (4,) named
  like ``eef_quat``.
* gripper: the columns of the state whose names contain ``gripper`` or ``finger``; else a
  feature of shape (1,) or (2,) whose name contains ``gripper``.
"""

from __future__ import annotations

import re
from collections.abc import Mapping

_SEP = r"[._\-\s]"
# Words in the common part of a column group that mean the group is not the end-effector position.
_NOT_POSITION = re.compile(
    r"vel|acc|force|torque|effort|rot|ori|ang|euler|axis|quat|target|goal|obj|cube|"
    r"delta|cmd|command|joint"
)
_POSITION_NAMES = re.compile(r"(^|[._])(eef|ee|tcp|end_effector|endeffector)[._]?(pos|position|xyz)$")
_QUAT_NAMES = re.compile(r"(^|[._])(eef|ee|tcp|end_effector|endeffector)[._]?(quat|quaternion|orientation)$")
# A dimension name usable inside ``name[a,b]``: no separators of the spec syntax, not an integer.
_SAFE_NAME = re.compile(r"^[^\[\](),\s]+$")


def _axis_groups(names: list[str], axes: str) -> dict[tuple[str, str], dict[str, int]]:
    """Group column indices by the name around a single axis letter at either end of the name.

    ``"eef_pos_x"`` -> key ``("eef_pos_", "")``, axis ``x``; ``"x.pos"`` -> ``("", ".pos")``.
    """
    groups: dict[tuple[str, str], dict[str, int]] = {}
    for i, raw in enumerate(names):
        n = raw.lower()
        m = re.fullmatch(rf"(?P<pre>.*{_SEP}|)(?P<ax>[{axes}])", n) or re.fullmatch(
            rf"(?P<ax>[{axes}])(?P<post>{_SEP}.*)", n
        )
        if m:
            key = (m.groupdict().get("pre") or "", m.groupdict().get("post") or "")
            groups.setdefault(key, {}).setdefault(m.group("ax"), i)
    return groups


def _spec(feature: str, names: list[str], cols: list[int]) -> str:
    """``feature[a,b,c]`` by dimension name where every name is safe to write, else by index."""
    picked = [names[i] for i in cols]
    if all(_SAFE_NAME.match(p) and not re.fullmatch(r"-?\d+", p) for p in picked) and len(set(picked)) == len(picked):
        return f"{feature}[{','.join(picked)}]"
    if cols == list(range(cols[0], cols[-1] + 1)):
        return f"{feature}[{cols[0]}:{cols[-1] + 1}]"
    return f"{feature}[{','.join(map(str, cols))}]"


def _candidates(features: Mapping[str, Mapping]) -> list[tuple[str, list[str] | None, tuple[int, ...]]]:
    """Numeric observation features: (name, dimension names, shape), ``observation.state`` first."""
    out = []
    for key, feat in features.items():
        if not key.startswith("observation.") or feat.get("dtype") in ("image", "video", "string"):
            continue
        shape = tuple(int(s) for s in feat.get("shape") or ())
        out.append((key, dim_names(feat), shape))
    return sorted(out, key=lambda c: (c[0] != "observation.state", c[0]))


def _position(cands) -> str | None:
    for key, names, _ in cands:
        if not names:
            continue
        for (pre, post), axes in _axis_groups(names, "xyz").items():
            if set(axes) == {"x", "y", "z"} and not _NOT_POSITION.search(pre + post):
                return _spec(key, names, [axes[a] for a in "xyz"])
    for key, _, shape in cands:
        if shape == (3,) and _POSITION_NAMES.search(key.lower()):
            return key
    return None


def _quaternion(cands) -> str | None:
    for key, names, _ in cands:
        if not names:
            continue
        lower = [n.lower() for n in names]
        # "qx".."qw": the axis letter follows a q.
        q = {n[-1]: i for i, n in enumerate(lower) if re.fullmatch(rf"(.*{_SEP}|)q[xyzw]", n)}
        if set(q) == set("xyzw"):
            return _spec(key, names, [q[a] for a in "xyzw"])
        for (pre, post), axes in _axis_groups(names, "xyzw").items():
            if set(axes) == set("xyzw") and "quat" in pre + post:
                return _spec(key, names, [axes[a] for a in "xyzw"])
    for key, _, shape in cands:
        if shape == (4,) and _QUAT_NAMES.search(key.lower()):
            return key
    return None


def _gripper(cands) -> str | None:
    for key, names, _ in cands:
        if names:
            cols = [i for i, n in enumerate(names) if re.search("gripper|finger", n.lower())]
            if cols:
                return _spec(key, names, cols)
    for key, _, shape in cands:
        if shape in ((1,), (2,)) and "gripper" in key.lower():
            return key
    return None


def dim_names(feature: Mapping) -> list[str] | None:
    """Column names of a feature: ``names`` as a list, or the one list of a ``{"motors": [...]}`` dict."""
    names = feature.get("names")
    if isinstance(names, dict) and len(names) == 1:
        names = next(iter(names.values()))
    return [str(n) for n in names] if isinstance(names, list) else None


def propose_key_specs(features: Mapping[str, Mapping]) -> dict[str, str]:
    """Key specs guessed from a LeRobot ``features`` dict (``meta/info.json``), by the module's rules.

    Returns:
        A subset of ``{"eef_pos": spec, "eef_quat": spec, "gripper": spec}``: only the fields a
        rule matched. Example: a state named ``x, y, z, qx, qy, qz, qw, finger_l, finger_r`` gives
        ``observation.state[x,y,z]``, ``observation.state[qx,qy,qz,qw]``,
        ``observation.state[finger_l,finger_r]``.
    """
    cands = _candidates(features)
    found = {"eef_pos": _position(cands), "eef_quat": _quaternion(cands), "gripper": _gripper(cands)}
    return {k: v for k, v in found.items() if v is not None}


__all__ = ["dim_names", "propose_key_specs"]
