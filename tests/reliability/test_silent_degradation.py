"""Input that used to be accepted with exit 0 and a quietly worse result.

Each case runs the real CLI on a tiny dataset built here and asserts what a user sees: either
exactly one ``error:`` line (exit 2) that names the demo, key or path at fault and nothing
written, or exactly one ``warning:`` line naming the demo and key while the command goes on.
The input is unchanged either way.
"""

from __future__ import annotations

import os
import stat
from pathlib import Path

import h5py
import numpy as np
import pytest
from typer.testing import CliRunner

from reliability.reachable import assert_unchanged, snapshot  # tests/ is on sys.path (conftest)
from s2i.cli.main import app
from s2i_eval.testing import datasets as synthetic


def _invoke(*args: object):
    return CliRunner().invoke(app, [str(a) for a in args])


def _lines(result, kind: str) -> list[str]:
    return [line for line in result.output.splitlines() if line.startswith(f"{kind}:")]


def _refused(result, *words: str) -> str:
    """The one ``error:`` line of a refused command, which must name ``words``."""
    assert result.exit_code == 2, result.output
    assert "Traceback" not in result.output
    errors = _lines(result, "error")
    assert len(errors) == 1, result.output
    for word in words:
        assert word in errors[0], errors[0]
    return errors[0]


def _h5(folder: Path, episodes=None, masks=None) -> Path:
    eps = episodes if episodes is not None else synthetic.synthetic_episodes(lengths=(20, 24, 18))
    return synthetic.write_robomimic(folder / "in.hdf5", eps, masks)


# --- key options: a key the user names must exist --------------------------------------------


@pytest.mark.parametrize("flag, key", [("--eef-quat-key", "robot0_eef_quatt"), ("--gripper-key", "robot0_grip")])
@pytest.mark.parametrize("command", ["segment", "optimize"])
def test_misspelled_key_option_is_an_error(tmp_path, command, flag, key):
    inp = _h5(tmp_path)
    before = snapshot([inp])
    result = _invoke(command, inp, "-o", tmp_path / "out.hdf5", flag, key, "-q")
    line = _refused(result, repr(key), flag, "robot0_eef_quat", "robot0_gripper_qpos")  # the keys that exist
    assert "demo_0" in line
    assert not (tmp_path / "out.hdf5").exists()
    assert_unchanged(before)


def test_misspelled_key_option_is_an_error_for_run(tmp_path):
    inp = _h5(tmp_path)
    result = _invoke("run", inp, "--expert-demos", "demo_0", "-o", tmp_path / "out.hdf5",
                     "--eef-quat-key", "eef_quat", "-q", "--no-report", "--epochs", "1")
    _refused(result, "'eef_quat'", "--eef-quat-key", "robot0_eef_quat")
    assert not (tmp_path / "out.hdf5").exists()


def test_default_keys_missing_from_every_demo_stay_lenient(tmp_path):
    """The defaults are robomimic's names: a dataset without them is relabeled without them."""
    eps = synthetic.synthetic_episodes(lengths=(20, 24))
    for ep in eps:
        del ep["robot0_eef_quat"], ep["robot0_gripper_qpos"]
    inp = _h5(tmp_path, eps)
    result = _invoke("optimize", inp, "-o", tmp_path / "out.hdf5", "-q")
    assert result.exit_code == 0, result.output
    assert not _lines(result, "error") and not _lines(result, "warning")


def test_key_option_off_with_empty_string(tmp_path):
    inp = _h5(tmp_path)
    result = _invoke("optimize", inp, "-o", tmp_path / "out.hdf5", "--eef-quat-key", "", "--gripper-key", "", "-q")
    assert result.exit_code == 0, result.output


def test_key_named_in_a_config_file_must_exist(tmp_path):
    """A [keys] value other than the default was named by the user; the defaults (which a run
    folder's config.toml lists too) stay lenient."""
    inp = _h5(tmp_path)
    bad = tmp_path / "bad.toml"
    bad.write_text('[keys]\neef_quat = "robot0_quat"\n')
    result = _invoke("run", inp, "--config", bad, "--expert-demos", "demo_0", "-o", tmp_path / "out.hdf5", "-q",
                     "--no-report", "--epochs", "1")
    _refused(result, "'robot0_quat'", "--eef-quat-key")
    from s2i.cli.options import keys_of

    keys = keys_of(None, None, None, None, {"eef_quat": "robot0_eef_quat", "gripper": "robot0_gripper_qpos"})
    assert keys.required == ()
    assert keys_of(None, "robot0_eef_quat", None).required == ("eef_quat",)  # given on the command line
    assert keys_of(None, "", "").required == () and keys_of(None, "", "").eef_quat is None


# --- one demo without the quaternion or the gripper among demos that have it ---------------------


@pytest.mark.parametrize("key, flag", [("robot0_eef_quat", "--eef-quat-key"), ("robot0_gripper_qpos", "--gripper-key")])
@pytest.mark.parametrize("command", ["segment", "optimize"])
def test_one_demo_without_the_quaternion_is_refused(tmp_path, command, key, flag):
    eps = synthetic.synthetic_episodes(lengths=(20, 24, 18))
    del eps[1][key]
    inp = _h5(tmp_path, eps)
    before = snapshot([inp])
    result = _invoke(command, inp, "-o", tmp_path / "out.hdf5", "-q")
    _refused(result, "demo_1", repr(key), "demo_0", flag, "--demos")
    assert not (tmp_path / "out.hdf5").exists()
    assert_unchanged(before)
    # Either way out that the message offers works.
    ok = _invoke(command, inp, "-o", tmp_path / "out2.hdf5", "-q", flag, "")
    assert ok.exit_code == 0, ok.output
    ok = _invoke(command, inp, "-o", tmp_path / "out3.hdf5", "-q", "--demos", "demo_0,demo_2")
    assert ok.exit_code == 0, ok.output


def test_first_demo_without_the_quaternion_is_refused_for_run(tmp_path):
    eps = synthetic.synthetic_episodes(lengths=(20, 24, 18))
    del eps[0]["robot0_eef_quat"]
    inp = _h5(tmp_path, eps)
    result = _invoke("run", inp, "--expert-demos", "demo_2", "-o", tmp_path / "out.hdf5", "-q", "--no-report",
                     "--epochs", "1")
    _refused(result, "demo_0", "demo_1", "'robot0_eef_quat'")


# --- --only-low on an input without quality labels -----------------------------------------------


def test_only_low_on_a_segment_output_says_there_are_no_labels(tmp_path):
    inp = _h5(tmp_path)
    seg = tmp_path / "seg.hdf5"
    assert _invoke("segment", inp, "-o", seg, "-q").exit_code == 0
    before = snapshot([seg])
    result = _invoke("optimize", seg, "-o", tmp_path / "out.hdf5", "--only-low", "-q")
    _refused(result, "no quality labels", "s2i segment", "s2i run", "--only-low", "demo_0")
    assert not (tmp_path / "out.hdf5").exists()
    assert_unchanged(before)


# --- a filter key named like a demo ---------------------------------------------------------------


@pytest.mark.parametrize("option", ["--demos", "--expert-demos"])
def test_filter_key_named_like_a_demo_is_ambiguous(tmp_path, option):
    inp = _h5(tmp_path, masks={"demo_1": ["demo_0", "demo_2"]})
    before = snapshot([inp])
    args = ["segment", inp, "-o", tmp_path / "out.hdf5", "-q"] if option == "--demos" else \
        ["run", inp, "-o", tmp_path / "out.hdf5", "-q", "--no-report", "--epochs", "1"]
    result = _invoke(*args, option, "demo_1")
    _refused(result, "'demo_1'", "episode", "filter key", "'demo_1,'", "'mask/demo_1'")
    assert not (tmp_path / "out.hdf5").exists()
    assert_unchanged(before)


def test_filter_key_named_like_a_demo_either_way(tmp_path):
    inp = _h5(tmp_path, masks={"demo_1": ["demo_0", "demo_2"], "better": ["demo_2"]})
    from s2i.formats import open_dataset

    with open_dataset(inp) as r:
        assert r.resolve_names("demo_1,") == ["demo_1"]
        assert r.resolve_names("mask/demo_1") == ["demo_0", "demo_2"]
        assert r.resolve_names("better") == ["demo_2"]  # a filter key of its own name is not ambiguous
        assert r.resolve_names("mask/better") == ["demo_2"]
    result = _invoke("segment", inp, "-o", tmp_path / "out.hdf5", "-q", "--demos", "mask/demo_1")
    assert result.exit_code == 0, result.output
    assert "2 demos" in result.output


# --- the output's suffix names another format than the input's ----------------------------------


def _inputs(folder: Path) -> dict[str, Path]:
    eps = synthetic.synthetic_episodes(lengths=(20, 24, 18))
    return {"robomimic": _h5(folder, eps), "npz": synthetic.write_npz(folder / "in_npz", eps),
            "zarr": synthetic.write_zarr(folder / "in_zarr", eps)}


@pytest.mark.parametrize("source, out, fix", [
    ("robomimic", "out.zarr", "out.hdf5"), ("robomimic", "out.npz", "out.hdf5"),
    ("zarr", "out.hdf5", "out.zarr"), ("npz", "out.h5", "out"), ("npz", "out.zarr", "out"),
])
def test_output_suffix_of_another_format_is_refused(tmp_path, source, out, fix):
    pytest.importorskip("zarr")
    inp = _inputs(tmp_path)[source]
    before = snapshot([inp])
    for command in ("segment", "optimize"):
        result = _invoke(command, inp, "-o", tmp_path / out, "-q")
        _refused(result, str(tmp_path / out), source, str(tmp_path / fix))
        assert not (tmp_path / out).exists()
    assert_unchanged(before)


def test_output_suffix_of_the_same_format_is_written(tmp_path):
    pytest.importorskip("zarr")
    inputs = _inputs(tmp_path)
    for source, out in (("robomimic", "a.h5"), ("robomimic", "b"), ("zarr", "c.zarr"), ("npz", "d.npz"), ("npz", "e")):
        result = _invoke("segment", inputs[source], "-o", tmp_path / out, "-q")
        assert result.exit_code == 0, result.output
        from s2i.formats import get_format

        assert get_format(None, tmp_path / out).name == source


# --- output folders get the mode a plain mkdir gives ----------------------------------------------


@pytest.fixture
def umask():
    def set_(mask: int) -> None:
        os.umask(mask)

    old = os.umask(0o022)
    yield set_
    os.umask(old)


@pytest.mark.parametrize("mask", [0o022, 0o027], ids=["umask022", "umask027"])
@pytest.mark.parametrize("source", ["npz", "lerobot", "zarr"])
def test_output_folder_mode_follows_the_umask(tmp_path, umask, source, mask):
    if source == "zarr":
        pytest.importorskip("zarr")
    if source == "lerobot":
        pytest.importorskip("pyarrow")
    umask(mask)
    eps = synthetic.synthetic_episodes(lengths=(20, 24, 18))
    inp = getattr(synthetic, f"write_{source}")(tmp_path / f"in_{source}", eps)
    keys = synthetic.KEYMAPS[source]
    out = tmp_path / f"out_{source}{'.zarr' if source == 'zarr' else ''}"
    result = _invoke("segment", inp, "-o", out, "-q", "--eef-pos-key", keys.eef_pos, "--eef-quat-key", keys.eef_quat,
                     "--gripper-key", keys.gripper)
    assert result.exit_code == 0, result.output
    want = 0o777 & ~mask
    assert stat.S_IMODE(out.stat().st_mode) == want, oct(out.stat().st_mode)
    folders = [p for p in out.rglob("*") if p.is_dir()]
    assert all(stat.S_IMODE(p.stat().st_mode) == want for p in folders), [
        (str(p), oct(p.stat().st_mode)) for p in folders]


# --- data the metadata does not list, entries that are not archives ------------------------------


def _drop_episode_meta(path: Path, index: int, version: str) -> None:
    if version == "v2.1":
        f = path / "meta" / "episodes.jsonl"
        lines = [line for line in f.read_text().splitlines() if f'"episode_index": {index},' not in line]
        f.write_text("\n".join(lines) + "\n")
        return
    import pyarrow.parquet as pq

    f = path / "meta" / "episodes" / "chunk-000" / "file-000.parquet"
    tbl = pq.read_table(f)
    pq.write_table(tbl.filter(tbl.column("episode_index").to_numpy() != index), f)


@pytest.mark.parametrize("version, index", [("v3.0", 1), ("v3.0", 2), ("v2.1", 1)])
def test_lerobot_rows_of_an_unlisted_episode_are_refused(tmp_path, version, index):
    pytest.importorskip("pyarrow")
    inp = synthetic.write_lerobot(tmp_path / "in_lerobot", synthetic.synthetic_episodes(lengths=(20, 24, 18)),
                                  version=version)
    _drop_episode_meta(inp, index, version)
    before = snapshot([inp])
    keys = synthetic.KEYMAPS["lerobot"]
    for command in ("inspect", "segment"):
        out = [] if command == "inspect" else ["-o", tmp_path / "out"]
        result = _invoke(command, inp, *out, "--eef-pos-key", keys.eef_pos, "--eef-quat-key", keys.eef_quat,
                         "--gripper-key", keys.gripper)
        _refused(result, f"episode {index}", "meta/episodes", "drop")
    assert not (tmp_path / "out").exists()
    assert_unchanged(before)


@pytest.mark.parametrize("kind", ["folder", "broken link"])
def test_npz_entry_that_is_not_an_archive_is_refused(tmp_path, kind):
    inp = synthetic.write_npz(tmp_path / "in_npz", synthetic.synthetic_episodes(lengths=(20, 24, 18)))
    odd = inp / "episode_3.npz"
    if kind == "folder":
        odd.mkdir()
        (odd / "actions.npy").write_bytes(b"")
    else:
        odd.symlink_to(tmp_path / "nowhere.npz")
    before = snapshot([inp])
    for command in ("inspect", "segment"):
        out = [] if command == "inspect" else ["-o", tmp_path / "out"]
        result = _invoke(command, inp, *out, "-q" if out else "--json")
        # a broken link is refused when the dataset is opened, as in every folder format
        _refused(result, str(odd), "episode_3", "not an .npz archive" if kind == "folder" else "which does not exist")
    assert not (tmp_path / "out").exists()
    assert_unchanged(before)


# --- expert demos of another task -----------------------------------------------------------------

FAST_RUN = ["--num-positive", "8", "--num-negative", "8", "--epochs", "1", "--image-size", "32", "-q", "--no-report"]


@pytest.mark.parametrize("expert_env", ["Lift", "Synthetic"])
def test_expert_file_of_another_task_warns(tmp_path, expert_env):
    pytest.importorskip("torch")
    import json

    mixed = _h5(tmp_path, synthetic.synthetic_episodes(lengths=(30, 34, 28, 31), seed=1))
    expert = synthetic.write_robomimic(tmp_path / "expert.hdf5", synthetic.synthetic_episodes(lengths=(30, 32)))
    with h5py.File(expert, "r+") as f:
        f["data"].attrs["env_args"] = json.dumps({"env_name": expert_env, "type": 1, "env_kwargs": {}})
    before = snapshot([mixed, expert])
    result = _invoke("run", mixed, "--expert", expert, "-o", tmp_path / "out.hdf5", *FAST_RUN)
    assert result.exit_code == 0, result.output
    warned = [line for line in _lines(result, "warning") if "task" in line]
    if expert_env == "Synthetic":
        assert not warned, result.output
    else:
        assert len(warned) == 1, result.output
        for word in (str(expert), "'Lift'", str(mixed), "'Synthetic'", "env_name"):
            assert word in warned[0], warned[0]
    assert_unchanged(before)
