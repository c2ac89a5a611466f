"""``s2i bench`` through typer's CliRunner (no training: transform, listing, tables)."""

from __future__ import annotations

import json
from pathlib import Path

import h5py
from typer.testing import CliRunner

from s2i_eval.cli.bench import app

runner = CliRunner()


def test_methods_and_profiles_list() -> None:
    r = runner.invoke(app, ["methods"])
    assert r.exit_code == 0 and "l2d_oracle" in r.stdout and "s2i_norelabel" in r.stdout
    r = runner.invoke(app, ["profiles"])
    assert r.exit_code == 0 and "quick" in r.stdout and "full" in r.stdout


def test_transform_writes_and_refuses_bad_input(mixed_h5: Path, tmp_path: Path) -> None:
    out = tmp_path / "l2d.hdf5"
    r = runner.invoke(app, ["transform", "l2d_oracle", str(mixed_h5), "-o", str(out)])
    assert r.exit_code == 0, r.output
    assert out.exists() and "utilization" in r.stdout
    r = runner.invoke(app, ["transform", "l2d_oracle", str(mixed_h5), "-o", str(out)])
    assert r.exit_code == 2 and "already exists" in r.output
    r = runner.invoke(app, ["transform", "s2i", str(mixed_h5), "-o", str(tmp_path / "s.hdf5")])
    assert r.exit_code == 2 and "annotation" in r.output
    r = runner.invoke(app, ["transform", "sal", str(mixed_h5), "-o", str(tmp_path / "sal.hdf5"), "--keep-fraction", "1"])
    assert r.exit_code == 0, r.output
    with h5py.File(mixed_h5, "r") as f:
        assert f"sal: {len(f['data'])} demos" in r.stdout
    r = runner.invoke(app, ["transform", "sal", str(mixed_h5), "-o", str(tmp_path / "x.hdf5"), "--keep-fraction", "1.5"])
    assert r.exit_code == 2 and "(0, 1]" in r.output and not (tmp_path / "x.hdf5").exists()


def test_run_rejects_a_bad_profile_before_any_work(tmp_path: Path) -> None:
    r = runner.invoke(app, ["run", "-o", str(tmp_path / "r"), "--profile", "quick", "--methods", "s2i"])
    assert r.exit_code == 2 and "original" in r.output
    assert not (tmp_path / "r").exists()


def test_table_rebuilds_from_cells(tmp_path: Path) -> None:
    for m, v in (("original", 0.5), ("s2i", 0.75)):
        p = tmp_path / "cells" / "lift-10" / m / "seed_1.json"
        p.parent.mkdir(parents=True)
        p.write_text(json.dumps({"setting": "lift-10", "method": m, "seed": 1, "utilization": 1.0, "checkpoints": [
            {"iteration": 10, "success_rate": v, "successes": 1, "episodes": 2, "mean_steps": 3.0}]}))
    r = runner.invoke(app, ["table", str(tmp_path), "--last-n", "1"])
    assert r.exit_code == 0, r.output
    assert "+50.00%" in (tmp_path / "table.md").read_text()


def test_table_shows_every_method_with_cells_even_if_the_last_run_named_fewer(tmp_path: Path) -> None:
    for m, v in (("original", 0.5), ("seg_discard", 0.25), ("s2i", 0.75)):
        p = tmp_path / "cells" / "lift-10" / m / "seed_1.json"
        p.parent.mkdir(parents=True)
        p.write_text(json.dumps({"setting": "lift-10", "method": m, "seed": 1, "utilization": 1.0, "checkpoints": [
            {"iteration": 10, "success_rate": v, "successes": 1, "episodes": 2, "mean_steps": 3.0}]}))
    (tmp_path / "profile.json").write_text(json.dumps({"name": "quick", "policy": "diffusion", "last_n": 1,
                                                       "methods": ["original", "s2i"], "settings": ["lift-10"]}))
    r = runner.invoke(app, ["table", str(tmp_path)])
    assert r.exit_code == 0, r.output
    md = (tmp_path / "table.md").read_text()
    assert "Segment-level selection" in md and "-50.00%" in md and "+50.00%" in md
    assert "Diffusion Policy" in md


def test_to_absolute_refuses_a_missing_or_non_hdf5_input(tmp_path: Path) -> None:
    bad = tmp_path / "bad.hdf5"
    bad.write_text("not hdf5")
    for src, why in ((tmp_path / "missing.hdf5", "does not exist"), (bad, "not an HDF5 file")):
        r = runner.invoke(app, ["to-absolute", str(src), "-o", str(tmp_path / "out.hdf5")])
        assert r.exit_code == 2 and why in r.output
        assert not (tmp_path / "out.hdf5").exists()
