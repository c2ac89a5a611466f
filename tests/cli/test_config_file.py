"""Options have one source: the config dataclasses give the command line its defaults and help,
a TOML ``--config`` file sets any field, and every run folder's ``config.toml`` reruns the run."""

from __future__ import annotations

import dataclasses
import json

import click
import h5py
import numpy as np
import pytest
import typer
from typer.testing import CliRunner

from factories import make_robomimic
from s2i.annotate import RunConfig
from s2i.cli import options
from s2i.cli.main import app
from s2i.optimization import OptimizationConfig
from s2i.segmentation import SegmentationConfig
from s2i.selection.config import SelectionConfig

runner = CliRunner()
FAST = ["--num-positive", "30", "--num-negative", "30", "--epochs", "1", "-q", "--no-report"]

#: Command line flag -> (config class, field) of every stage option.
STAGE_FLAGS = {
    "--min-gap": (SegmentationConfig, "min_gap"), "--velocity-keyframes": (SegmentationConfig, "velocity_keyframes"),
    "--velocity-threshold": (SegmentationConfig, "velocity_threshold"),
    "--gripper-source": (SegmentationConfig, "gripper_source"),
    "--delta-theta": (OptimizationConfig, "delta_theta"), "--action-type": (OptimizationConfig, "action_type"),
    "--pos-scale": (OptimizationConfig, "pos_scale"), "--rot-scale": (OptimizationConfig, "rot_scale"),
    "--relabel-mode": (OptimizationConfig, "relabel_mode"), "--gripper-hold": (OptimizationConfig, "gripper_hold"),
    "--backbone": (SelectionConfig, "backbone"), "--epochs": (SelectionConfig, "epochs"),
    "--image-size": (SelectionConfig, "image_size"), "--k": (SelectionConfig, "k"),
    "--delta-c": (SelectionConfig, "delta_c"), "--smoothness-weight": (SelectionConfig, "smoothness_weight"),
    "--self-training": (SelectionConfig, "self_training"), "--num-positive": (SelectionConfig, "n_positive_per_demo"),
    "--num-negative": (SelectionConfig, "n_negative_per_demo"),
    "--pretrained-weights": (SelectionConfig, "pretrained_weights"), "--seed": (SelectionConfig, "seed"),
    "--train-threads": (SelectionConfig, "train_threads"), "--optimize": (RunConfig, "optimize"),
}


def _commands() -> dict[str, click.Command]:
    group = typer.main.get_command(app)
    return {name: group.commands[name] for name in ("segment", "optimize", "run")}


def test_every_stage_option_takes_default_and_help_from_its_config_field():
    seen = set()
    for name, cmd in _commands().items():
        for param in cmd.params:
            flag = next((f for f in param.opts if f in STAGE_FLAGS), None)
            if flag is None:
                continue
            seen.add(flag)
            cls, field = STAGE_FLAGS[flag]
            default = {f.name: f for f in dataclasses.fields(cls)}[field].default
            assert param.default is None, f"{name} {flag}: a default of its own ({param.default!r})"
            assert param.show_default == ("off" if default is None else str(default)), f"{name} {flag}"
            doc = options.field_docs(cls)[field].replace("``", "")
            assert doc.split(".")[0][1:] in param.help.replace("\\", ""), f"{name} {flag}: help is not the field's"
    assert seen == set(STAGE_FLAGS)


def test_field_docs_reads_google_style_attributes():
    class C:
        """Doc.

        Attributes:
            a: first line
                continued.
            b, c: shared text.
            d / e: slashed.
        """

    assert options.field_docs(C) == {"a": "first line continued.", "b": "shared text.", "c": "shared text.",
                                     "d": "slashed.", "e": "slashed."}


@pytest.fixture
def data(tmp_path):
    pytest.importorskip("torch")
    mixed = make_robomimic(tmp_path / "mixed.hdf5", n=5, length=60, seed=1)
    expert = make_robomimic(tmp_path / "expert.hdf5", n=2, length=60, seed=2)
    return mixed, expert


def _arrays(path):
    with h5py.File(path, "r") as f:
        return {f"{d}/{k}": v[()] for d in f["data"] for k, v in f["data"][d].items() if isinstance(v, h5py.Dataset)}


def test_a_run_folders_config_reruns_the_run(tmp_path, data):
    mixed, expert = data
    first = tmp_path / "a.hdf5"
    r = runner.invoke(app, ["run", str(mixed), "--expert", str(expert), "-o", str(first), "--k", "7",
                            "--min-gap", "12", "--relabel-mode", "target", *FAST])
    assert r.exit_code == 0, r.output
    cfg = tmp_path / "a_s2i" / "config.toml"
    assert cfg.is_file()
    second = tmp_path / "b.hdf5"
    r = runner.invoke(app, ["run", "--config", str(cfg), "-o", str(second), "-q", "--no-report"])
    assert r.exit_code == 0, r.output
    a, b = _arrays(first), _arrays(second)
    assert a.keys() == b.keys() and all(np.array_equal(a[k], b[k]) for k in a)
    sa, sb = (json.loads((tmp_path / f"{x}_s2i" / "summary.json").read_text()) for x in "ab")
    assert sa["config"] == sb["config"]
    assert sb["config"]["selection"]["k"] == 7 and sb["config"]["segmentation"]["min_gap"] == 12
    assert sb["config"]["optimization"]["relabel_mode"] == "target"
    # the command line wins over the file
    r = runner.invoke(app, ["run", "--config", str(cfg), "-o", str(tmp_path / "c.hdf5"), "--k", "5", "-q",
                            "--no-report"])
    assert r.exit_code == 0, r.output
    sc = json.loads((tmp_path / "c_s2i" / "summary.json").read_text())
    assert sc["config"]["selection"]["k"] == 5 and sc["config"]["segmentation"]["min_gap"] == 12


def test_segment_and_optimize_read_their_tables(tmp_path):
    data = make_robomimic(tmp_path / "in.hdf5", n=3, length=80, seed=4)
    cfg = tmp_path / "c.toml"
    cfg.write_text('[segmentation]\ngripper_source = "none"\nvelocity_keyframes = false\n\n'
                   '[optimization]\ndelta_theta = 30.0\n')
    for cmd in ("segment", "optimize"):
        by_file, by_flags = tmp_path / f"{cmd}_file.hdf5", tmp_path / f"{cmd}_flags.hdf5"
        assert runner.invoke(app, [cmd, str(data), "-o", str(by_file), "--config", str(cfg), "-q"]).exit_code == 0
        flags = ["--gripper-source", "none", "--no-velocity-keyframes"] + (["--delta-theta", "30"] if cmd == "optimize" else [])
        assert runner.invoke(app, [cmd, str(data), "-o", str(by_flags), *flags, "-q"]).exit_code == 0
        a, b = _arrays(by_file), _arrays(by_flags)
        assert a.keys() == b.keys() and all(np.array_equal(a[k], b[k]) for k in a)
    default = tmp_path / "default.hdf5"
    assert runner.invoke(app, ["segment", str(data), "-o", str(default), "-q"]).exit_code == 0
    assert _arrays(tmp_path / "segment_file.hdf5")["demo_0/s2i_boundaries"].tolist() == [0, 80]  # one segment
    assert len(_arrays(default)["demo_0/s2i_boundaries"]) > 2


@pytest.mark.parametrize("text, message", [
    ("[segmentation]\nmin_gapp = 3\n", "unknown key(s) min_gapp in [segmentation]"),
    ("[segmenation]\nmin_gap = 3\n", "unknown table [segmenation]"),
    ("[segmentation\nmin_gap = 3\n", "is not valid TOML"),
    ("segmentation = 3\n", "segmentation must be a table"),
    ("[segmentation]\nmin_gap = -2\n", "min_gap"),
    ("[selection]\nstyle_bow = 0.3\n", "no longer has"),
])
def test_a_bad_config_file_is_one_error_line_and_nothing_written(tmp_path, text, message):
    data = make_robomimic(tmp_path / "in.hdf5", n=2, length=40, seed=0)
    cfg = tmp_path / "c.toml"
    cfg.write_text(text)
    out = tmp_path / "o.hdf5"
    cmd = "run" if "selection" in text else "segment"
    args = [cmd, str(data), "-o", str(out), "--config", str(cfg)] + (["--expert-demos", "demo_0"] if cmd == "run" else [])
    r = runner.invoke(app, args)
    lines = [x for x in r.output.splitlines() if x.startswith("error:")]
    assert r.exit_code == 2 and len(lines) == 1 and message in lines[0], r.output
    assert not out.exists()
    assert runner.invoke(app, ["segment", str(data), "-o", str(out), "--config", str(tmp_path / "none.toml")]).exit_code == 2
