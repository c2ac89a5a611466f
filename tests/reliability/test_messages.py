"""Bad input that used to end in a traceback or in a message that named no file or no fix.

Each test builds a tiny damaged input, runs the real CLI on it and asserts the promise: exit
code 2, exactly one ``error:`` line that says what is wrong and where, no traceback, and the
input's bytes unchanged.
"""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import h5py
import numpy as np
import pytest
from reliability.reachable import (  # tests/ is on sys.path (conftest)
    assert_unchanged,
    snapshot,
)
from typer.testing import CliRunner

from s2i.cli.main import app
from s2i_eval.testing import datasets as synthetic

FAST_RUN = ["--num-positive", "8", "--num-negative", "8", "--epochs", "1", "--image-size", "32", "-q", "--no-report"]
LEROBOT_KEYS = ["--eef-pos-key", "observation.state[0:3]", "--eef-quat-key", "observation.state[3:7]",
                "--gripper-key", "observation.state[7:9]"]


def _episodes() -> list[dict]:
    return synthetic.synthetic_episodes(lengths=(40, 45, 38))


def _h5(folder: Path) -> Path:
    return synthetic.write_robomimic(folder / "in.hdf5", _episodes())


def invoke(args: list, inputs: list[Path]) -> tuple[int, str]:
    before = snapshot(inputs)
    result = CliRunner().invoke(app, [str(a) for a in args])
    assert_unchanged(before)
    assert "Traceback" not in result.output
    assert result.exception is None or isinstance(result.exception, SystemExit), repr(result.exception)
    return result.exit_code, result.output


def assert_one_error(code: int, output: str, pattern: str) -> str:
    errors = [line for line in output.splitlines() if line.startswith("error:")]
    assert code == 2, output
    assert len(errors) == 1, output
    assert re.search(pattern, errors[0]), errors[0]
    return errors[0]


def refused(args: list, inputs: list[Path], pattern: str) -> str:
    return assert_one_error(*invoke(args, inputs), pattern)


# -- robomimic -------------------------------------------------------------------------------

def test_group_inside_mask(tmp_path: Path) -> None:
    p = _h5(tmp_path)
    with h5py.File(p, "r+") as f:
        f.create_dataset("mask/good", data=np.array([b"demo_0"]))
        f.create_group("mask/sub")
    code, out = invoke(["optimize", p, "-o", tmp_path / "o.hdf5", "-q", "--demos", "good"], [p])
    assert code == 0, out
    code, out = invoke(["inspect", p], [p])
    assert code == 0 and "good" in out, out


def test_dangling_soft_link_in_data(tmp_path: Path) -> None:
    p = _h5(tmp_path)
    with h5py.File(p, "r+") as f:
        f["data/demo_9"] = h5py.SoftLink("/nowhere")
    refused(["optimize", p, "-o", tmp_path / "o.hdf5", "-q"], [p], r"in\.hdf5.*data/demo_9.*soft link.*/nowhere.*repair")


def test_truncated_hdf5_names_the_file_and_the_fix(tmp_path: Path) -> None:
    p = _h5(tmp_path)
    data = p.read_bytes()
    p.write_bytes(data[: len(data) - 100])
    refused(["optimize", p, "-o", tmp_path / "o.hdf5", "-q"], [p], r"in\.hdf5 is truncated.*copy it again")


def test_input_locked_by_a_writer(tmp_path: Path) -> None:
    p = _h5(tmp_path)
    code = f"import h5py, sys, time; f = h5py.File({str(p)!r}, 'a'); print('open', flush=True); sys.stdin.read()"
    writer = subprocess.Popen([sys.executable, "-c", code], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    try:
        assert writer.stdout.readline().strip() == "open"
        result = CliRunner().invoke(app, ["optimize", str(p), "-o", str(tmp_path / "o.hdf5"), "-q"])
    finally:
        writer.communicate("")
    line = assert_one_error(result.exit_code, result.output, r"in\.hdf5 is in use.*writing.*lock")
    assert "HDF5_USE_FILE_LOCKING=FALSE" in line and "errno = 11" not in line


def test_duplicated_filter_key_entry_is_taken_once(tmp_path: Path) -> None:
    p = synthetic.write_robomimic(tmp_path / "in.hdf5", _episodes(), masks={"m": ["demo_0", "demo_0", "demo_1"]})
    code, out = invoke(["optimize", p, "-o", tmp_path / "o.hdf5", "-q", "--demos", "m"], [p])
    assert code == 0, out
    assert "annotated twice" not in out
    assert re.search(r"warning: filter key 'm'.*demo_0.*more than once", out), out


def _segmented(tmp_path: Path, edit) -> Path:
    p = _h5(tmp_path)
    seg = tmp_path / "seg.hdf5"
    result = CliRunner().invoke(app, ["segment", str(p), "-o", str(seg), "-q"])
    assert result.exit_code == 0, result.output
    with h5py.File(seg, "r+") as f:
        edit(f["data/demo_0"])
    return seg


def test_annotation_without_quality(tmp_path: Path) -> None:
    seg = _segmented(tmp_path, lambda d: d.pop("s2i_quality"))
    for extra in ([], ["--only-low"]):
        refused(["optimize", seg, "-o", tmp_path / "o.hdf5", "-q", *extra], [seg],
                r"seg\.hdf5: demo_0 has s2i_boundaries but no s2i_quality.*incomplete")


def test_annotation_with_non_increasing_boundaries(tmp_path: Path) -> None:
    def swap(demo):
        b = demo["s2i_boundaries"][()]
        b[1], b[2] = b[2], b[1]
        del demo["s2i_boundaries"]
        demo["s2i_boundaries"] = b

    seg = _segmented(tmp_path, swap)
    refused(["optimize", seg, "-o", tmp_path / "o.hdf5", "-q"], [seg], r"seg\.hdf5: demo_0: s2i_boundaries.*increase strictly")


def test_npz_annotation_without_score(tmp_path: Path) -> None:
    p = synthetic.write_npz(tmp_path / "in_npz", _episodes())
    seg = tmp_path / "seg_npz"
    assert CliRunner().invoke(app, ["segment", str(p), "-o", str(seg), "-q"]).exit_code == 0
    arrays = dict(np.load(seg / "episode_1.npz"))
    del arrays["s2i_score"]
    np.savez(seg / "episode_1.npz", **arrays)
    refused(["optimize", seg, "-o", tmp_path / "o_npz", "-q"], [seg], r"episode_1\.npz has s2i_boundaries but no s2i_score")


# -- npz, zarr, LeRobot ----------------------------------------------------------------------

@pytest.mark.parametrize("key", ["actions", "object"])
def test_npz_object_array(tmp_path: Path, key: str) -> None:
    p = synthetic.write_npz(tmp_path / "in_npz", _episodes())
    ep = _episodes()[0]
    ep[key] = np.array([None] * 40, dtype=object)
    np.savez(p / "episode_0.npz", **ep)
    refused(["optimize", p, "-o", tmp_path / "o_npz", "-q"], [p], rf"episode_0\.npz: array '{key}' holds Python objects")


def test_zarr_corrupt_zarray(tmp_path: Path) -> None:
    p = synthetic.write_zarr(tmp_path / "in_zarr", _episodes())
    (p / "data" / "action" / ".zarray").write_text("{not json")
    refused(["optimize", p, "-o", tmp_path / "o_zarr", "-q"], [p], r"in_zarr.*data/action/\.zarray is not valid JSON")


def test_zarr_corrupt_chunk(tmp_path: Path) -> None:
    p = synthetic.write_zarr(tmp_path / "in_zarr", _episodes())
    chunk = sorted(c for c in (p / "data" / "action").iterdir() if not c.name.startswith("."))[1]
    chunk.write_bytes(chunk.read_bytes()[:10])
    refused(["optimize", p, "-o", tmp_path / "o_zarr", "-q"], [p], r"in_zarr: data/action: a chunk file .*cannot be decoded")


def test_lerobot_shape_as_string(tmp_path: Path) -> None:
    p = synthetic.write_lerobot(tmp_path / "in_lerobot", _episodes())
    info_path = p / "meta" / "info.json"
    info = json.loads(info_path.read_text())
    info["features"]["action"]["shape"] = "7"
    info_path.write_text(json.dumps(info))
    refused(["optimize", p, "-o", tmp_path / "o_lerobot", "-q", *LEROBOT_KEYS], [p], r"info\.json.*'action'.*shape.*'7'")


def test_lerobot_truncated_episodes_meta(tmp_path: Path) -> None:
    p = synthetic.write_lerobot(tmp_path / "in_lerobot", _episodes())
    f = next((p / "meta" / "episodes").rglob("*.parquet"))
    f.write_bytes(f.read_bytes()[:200])
    refused(["optimize", p, "-o", tmp_path / "o_lerobot", "-q", *LEROBOT_KEYS], [p],
            r"meta/episodes/.*\.parquet is not a readable parquet file.*truncated")


# -- options ---------------------------------------------------------------------------------

def test_negative_seed(tmp_path: Path) -> None:
    p = _h5(tmp_path)
    refused(["run", p, "--expert-demos", "demo_0", "-o", tmp_path / "o.hdf5", *FAST_RUN, "--seed", "-1"], [p],
            r"seed must be .*-1")


def test_expert_demos_only_commas(tmp_path: Path) -> None:
    p = _h5(tmp_path)
    line = refused(["run", p, "--expert-demos", ",", "-o", tmp_path / "o.hdf5", *FAST_RUN], [p], r"--expert-demos ','")
    assert "--demos" not in line.replace("--expert-demos", "")


def test_checkpoint_is_a_folder(tmp_path: Path) -> None:
    p = _h5(tmp_path)
    (tmp_path / "ck").mkdir()
    refused(["run", p, "--expert-demos", "demo_0", "-o", tmp_path / "o.hdf5", *FAST_RUN, "--checkpoint", tmp_path / "ck"],
            [p], r"--checkpoint .*ck is a folder.*model\.pt")


class _NotATensor:
    pass


def test_checkpoint_with_python_objects_is_one_short_line(tmp_path: Path) -> None:
    torch = pytest.importorskip("torch")
    p = _h5(tmp_path)
    ck = tmp_path / "model.pt"
    torch.save({"format": _NotATensor()}, ck)
    line = refused(["run", p, "--expert-demos", "demo_0", "-o", tmp_path / "o.hdf5", *FAST_RUN, "--checkpoint", ck],
                   [p, ck], r"model\.pt is not an s2i selection model")
    assert "weights_only" not in line and len(line) < 400, line


# -- usage errors ----------------------------------------------------------------------------

@pytest.mark.parametrize("args, pattern", [
    (["optimize", "--bogus"], r"^error: s2i optimize: No such option: --bogus.*; see s2i optimize --help$"),
    (["optimize"], r"^error: s2i optimize: Missing argument 'data'; see s2i optimize --help$"),
    (["optimize", "in.hdf5", "-o", "o.hdf5", "--min-gap", "abc"], r"^error: s2i optimize: Invalid value for '--min-gap'"),
    (["bogus"], r"^error: s2i: No such command 'bogus'"),
])
def test_usage_error_is_one_line(args: list[str], pattern: str, tmp_path: Path) -> None:
    code, out = invoke(args, [])
    assert out.count("\n") == 1 and "╭" not in out and "Usage:" not in out, out
    assert_one_error(code, out, pattern)


def test_usage_error_from_the_console_script(tmp_path: Path) -> None:
    result = subprocess.run([sys.executable, "-c", "from s2i.cli.main import main; main()", "optimize", "--bogus"],
                            capture_output=True, text=True, cwd=tmp_path, check=False)
    assert result.returncode == 2
    assert result.stdout == ""
    assert re.fullmatch(r"error: \S+ optimize: No such option: --bogus.*\n", result.stderr), result.stderr


def test_help_is_unchanged() -> None:
    result = CliRunner().invoke(app, ["optimize", "--help"])
    assert result.exit_code == 0 and "Usage:" in result.output and "--out" in result.output
    result = CliRunner().invoke(app, [])
    assert "Usage:" in result.output and "optimize" in result.output and "error:" not in result.output


# -- the report after training ---------------------------------------------------------------

def _dollar_names(tmp_path: Path) -> Path:
    p = _h5(tmp_path)
    with h5py.File(p, "r+") as f:
        f["data"].move("demo_1", "demo_$x^$")
        f["data"].move("demo_2", "cost_$5")
    return p


RUN_WITH_REPORT = ["--num-positive", "8", "--num-negative", "8", "--epochs", "1", "--image-size", "32", "-q",
                   "--optimize", "all"]


def test_figures_draw_dollar_signs_literally() -> None:
    pytest.importorskip("matplotlib")
    from s2i.report import figures

    demos = [{"name": name, "length": 10, "segments": [{"start": 0, "stop": 10, "quality": 1}]}
             for name in ("demo_$x^$", "cost_$5", "a$b$c")]
    assert figures.timeline(demos).startswith(b"\x89PNG")
    assert figures.plain("demo_$x^$") == r"demo_\$x^\$"


@pytest.mark.slow
def test_demo_names_with_dollar_signs_in_the_report(tmp_path: Path) -> None:
    pytest.importorskip("matplotlib")
    pytest.importorskip("sklearn")
    p = _dollar_names(tmp_path)
    code, out = invoke(["run", p, "--expert-demos", "demo_0", "-o", tmp_path / "o.hdf5", *RUN_WITH_REPORT], [p])
    assert code == 0, out
    assert "warning:" not in out, out
    assert (tmp_path / "o_s2i" / "report" / "index.html").is_file()


def test_a_report_that_fails_loses_nothing(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    pytest.importorskip("matplotlib")
    from s2i import report

    def broken(*args, **kwargs):
        raise ValueError("a figure that cannot be drawn")

    monkeypatch.setattr(report, "write_report", broken)
    p = _h5(tmp_path)
    code, out = invoke(["run", p, "--expert-demos", "demo_0", "-o", tmp_path / "o.hdf5", *RUN_WITH_REPORT], [p])
    assert code == 0, out
    assert re.search(r"warning: the report could not be drawn \(ValueError: a figure.*s2i report .*o_s2i", out), out
    assert (tmp_path / "o.hdf5").is_file() and (tmp_path / "o_s2i" / "summary.json").is_file()


# -- a write that fails ----------------------------------------------------------------------

def _file_size_limit(limit: int):
    def preexec() -> None:
        import resource
        import signal

        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # the write fails with EFBIG instead of a kill
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))

    return preexec


@pytest.mark.parametrize("fmt", ["robomimic", "npz"])
def test_output_too_large_names_the_output(tmp_path: Path, fmt: str) -> None:
    eps = synthetic.synthetic_episodes(lengths=(400, 450, 380))
    if fmt == "robomimic":
        inp, out = synthetic.write_robomimic(tmp_path / "in.hdf5", eps), tmp_path / "o.hdf5"
    else:
        inp, out = synthetic.write_npz(tmp_path / "in_npz", eps, compressed=False), tmp_path / "o_npz"
    before = snapshot([inp])
    result = subprocess.run([sys.executable, "-c", "from s2i.cli.main import main; main()", "optimize", str(inp),
                             "-o", str(out), "-q"], capture_output=True, text=True, check=False,
                            preexec_fn=_file_size_limit(60_000))
    assert_unchanged(before)
    assert result.returncode == 2, result.stderr
    assert re.fullmatch(rf"error: cannot write {re.escape(str(out))}: File too large \(.*ulimit.*-o\)\n", result.stderr), \
        result.stderr
    assert not out.exists() and sorted(p.name for p in tmp_path.iterdir()) == [inp.name]


# -- numpy's RuntimeWarnings -----------------------------------------------------------------

def test_huge_quaternion_is_refused_without_a_raw_warning(tmp_path: Path) -> None:
    eps = _episodes()
    eps[0]["robot0_eef_quat"] = eps[0]["robot0_eef_quat"] * 1e200
    p = synthetic.write_robomimic(tmp_path / "in.hdf5", eps)
    code, out = invoke(["optimize", p, "-o", tmp_path / "o.hdf5", "-q"], [p])
    assert "RuntimeWarning" not in out, out
    assert_one_error(code, out, r"demo_0.*eef_quat at step 0 has norm .*unit quaternion")


def test_runtime_warning_is_one_line(capsys: pytest.CaptureFixture) -> None:
    import warnings

    from s2i.cli.common import handle_errors

    @handle_errors
    def command() -> None:
        warnings.simplefilter("always", RuntimeWarning)
        np.array([1e308]) * 10

    command()
    err = capsys.readouterr().err
    assert "RuntimeWarning" not in err and len(err.splitlines()) == 1, err
    assert re.match(r"warning: a computation met an extreme value \(overflow encountered in multiply", err), err


def test_damaged_training_state_is_one_short_line(tmp_path: Path) -> None:
    pytest.importorskip("torch")
    p = _h5(tmp_path)
    state = tmp_path / "model.training.pt"
    state.write_text("not a training state")
    line = refused(["run", p, "--expert-demos", "demo_0", "-o", tmp_path / "o.hdf5", *FAST_RUN,
                    "--checkpoint", tmp_path / "model.pt"], [p, state],
                   r"training state .*model\.training\.pt cannot be loaded.*delete it")
    assert "weights_only" not in line and len(line) < 400, line


@pytest.mark.parametrize("keep", [8, 100, 1000])
def test_hdf5_cut_short_anywhere(tmp_path: Path, keep: int) -> None:
    p = _h5(tmp_path)
    p.write_bytes(p.read_bytes()[:keep])
    refused(["optimize", p, "-o", tmp_path / "o.hdf5", "-q"], [p], r"in\.hdf5 (is truncated|cannot be opened as an HDF5).*copy it again")
