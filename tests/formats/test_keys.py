"""Key specs: parsing, column selection, and their errors."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from s2i.errors import ConfigError, DataError
from s2i.formats.keys import DictSource, FKSpec, KeySpec, load_pose, parse_key, select
from s2i.episode import KeyMap


@pytest.mark.parametrize(
    "spec, expected",
    [
        ("robot0_eef_pos", KeySpec("robot0_eef_pos")),
        ("observation.state[0:3]", KeySpec("observation.state", slice(0, 3))),
        ("observation.state[3:]", KeySpec("observation.state", slice(3, None))),
        ("state[::2]", KeySpec("state", slice(None, None, 2))),
        ("state[6]", KeySpec("state", (6,))),
        ("state[-1]", KeySpec("state", (-1,))),
        ("observation.state[x, y, z]", KeySpec("observation.state", ("x", "y", "z"))),
        ("obs/robot0_eef_pos", KeySpec("obs/robot0_eef_pos")),
    ],
)
def test_parse_plain_specs(spec, expected):
    assert parse_key(spec) == expected


def test_parse_fk_spec():
    spec = parse_key("fk(observation.state[0,1,2], robots/arm.xml, gripper, deg)")
    assert spec == FKSpec(KeySpec("observation.state", (0, 1, 2)), Path("robots/arm.xml"), "gripper", degrees=True)
    assert parse_key("fk(q, arm.urdf, tool0)").degrees is False


@pytest.mark.parametrize("bad", ["", "state[0:3", "state[]", "state[a:b]", "fk(state)", "fk(q, m.xml, site, cm)",
                                 "fk(fk(q, a, b), m.xml, s)", "state[1,,2]"])
def test_malformed_specs_are_config_errors(bad):
    with pytest.raises(ConfigError, match="spec|key"):
        parse_key(bad)


def test_select_columns():
    a = np.arange(20).reshape(2, 10)
    assert select(a, KeySpec("s", slice(0, 3))).tolist() == [[0, 1, 2], [10, 11, 12]]
    assert select(a, KeySpec("s", (9,))).shape == (2, 1)
    names = [f"d{i}" for i in range(10)]
    assert select(a, KeySpec("s", ("d2", "d0")), names).tolist() == [[2, 0], [12, 10]]
    assert select(np.arange(3), KeySpec("s", (0,))).shape == (3, 1)
    with pytest.raises(DataError, match="out of range"):
        select(a, KeySpec("s", (10,)))
    with pytest.raises(DataError, match="no dimension 'q'"):
        select(a, KeySpec("s", ("q",)), names)
    with pytest.raises(DataError, match="selects no column"):
        select(a, KeySpec("s", slice(5, 5)))


def test_load_pose_reads_slices_and_optional_keys():
    t = 6
    state = np.random.default_rng(0).normal(size=(t, 9))
    src = DictSource({"state": state, "cam": lambda: np.zeros((t, 4, 4, 3), np.uint8)})
    pos, quat, grip, images = load_pose(src, KeyMap("state[0:3]", "state[3:7]", "state[8]", ("cam",)), "ep")
    np.testing.assert_array_equal(pos, state[:, :3])
    np.testing.assert_array_equal(quat, state[:, 3:7])
    assert grip.shape == (t, 1) and images["cam"].shape == (t, 4, 4, 3)
    pos, quat, grip, images = load_pose(src, KeyMap("state[0:3]"), "ep")  # default quat/gripper keys absent
    assert quat is None and grip is None and images == {}
    with pytest.raises(DataError, match="--eef-pos-key"):
        load_pose(src, KeyMap("missing"), "ep")
