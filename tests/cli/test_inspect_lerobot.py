"""`s2i inspect` on LeRobot datasets whose pose the default (robomimic) key names do not find."""

from __future__ import annotations

import json

import pytest
from typer.testing import CliRunner

from s2i.cli.main import app
from s2i_eval.testing.datasets import synthetic_episodes, write_lerobot

pytest.importorskip("pyarrow")
runner = CliRunner()


def _inspect(*args):
    r = runner.invoke(app, ["inspect", *map(str, args), "--json"])
    assert r.exit_code == 0, r.output
    return json.loads(r.stdout)


def test_describes_and_proposes_keys_without_key_options(tmp_path):
    eps = synthetic_episodes()
    path = write_lerobot(tmp_path / "ds", eps)
    info = _inspect(path)
    assert info["demos"] == 3 and info["steps"] == sum(len(e["actions"]) for e in eps)
    assert info["features"]["observation.state"] == "float32 (9,)"
    assert "no key 'robot0_eef_pos'" in info["pose_keys_error"]
    assert info["proposed_keys"] == {"eef_pos": "observation.state[x,y,z]",
                                     "eef_quat": "observation.state[qx,qy,qz,qw]",
                                     "gripper": "observation.state[finger_l,finger_r]"}
    assert info["action_type_guess"] == "relative (with the proposed keys)"
    # The proposed options, passed back, find the pose: no error, the same description.
    specs = info["proposed_keys"]
    again = _inspect(path, "--eef-pos-key", specs["eef_pos"], "--eef-quat-key", specs["eef_quat"],
                     "--gripper-key", specs["gripper"])
    assert "pose_keys_error" not in again and again["action_type_guess"] == "relative"
    assert {k: again[k] for k in ("demos", "steps", "action_min", "action_max")} == \
        {k: info[k] for k in ("demos", "steps", "action_min", "action_max")}


def test_table_output_shows_the_specs_brackets(tmp_path):
    path = write_lerobot(tmp_path / "ds", synthetic_episodes())
    r = runner.invoke(app, ["inspect", str(path)])
    assert r.exit_code == 0, r.output
    assert "--eef-pos-key 'observation.state[x,y,z]'" in r.output
    assert "observation.state[qx,qy,qz,qw]" in r.output.replace("\n", "")  # in the table too, not eaten as markup


def test_unnamed_state_is_described_without_proposals(tmp_path):
    path = write_lerobot(tmp_path / "ds", synthetic_episodes())
    meta = path / "meta/info.json"
    info = json.loads(meta.read_text())
    info["features"]["observation.state"]["names"] = None
    meta.write_text(json.dumps(info))
    out = _inspect(path)
    assert out["demos"] == 3 and out["proposed_keys"] == {}
    assert out["action_type_guess"].startswith("unknown") and "--eef-pos-key" in out["proposed_keys_error"]


def test_other_formats_still_refuse_a_missing_key(tiny_hdf5):
    r = runner.invoke(app, ["inspect", str(tiny_hdf5), "--eef-pos-key", "nope"])
    assert r.exit_code == 2 and "no key 'nope'" in r.output
