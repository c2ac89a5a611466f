from pathlib import Path

import pytest
from typer.testing import CliRunner

from s2i.cli.main import app

runner = CliRunner()


def test_generate_validates_before_work(tmp_path: Path) -> None:
    r = runner.invoke(app, ["sim", "generate", "--task", "kitchen", "-n", "2", "-o", str(tmp_path / "x.hdf5")])
    assert r.exit_code == 2 and "unknown task" in r.output
    r = runner.invoke(app, ["sim", "generate", "--subset", "can-30", "--task", "lift", "-o", str(tmp_path / "x.hdf5")])
    assert r.exit_code == 2 and "belongs to task can" in r.output
    (tmp_path / "y.hdf5").write_bytes(b"")
    r = runner.invoke(app, ["sim", "generate", "--task", "lift", "-n", "1", "-o", str(tmp_path / "y.hdf5")])
    assert r.exit_code == 2 and "already exists" in r.output
    r = runner.invoke(app, ["sim", "generate", "--task", "lift", "-n", "1", "-o", str(tmp_path / "no" / "y.hdf5")])
    assert r.exit_code == 2 and "does not exist" in r.output


@pytest.mark.slow
def test_generate_and_replay_cli(tmp_path: Path) -> None:
    out = tmp_path / "l.hdf5"
    r = runner.invoke(app, ["sim", "generate", "--task", "lift", "-n", "1", "--seed", "3", "-o", str(out), "-j", "1", "-q"])
    assert r.exit_code == 0, r.output
    assert out.exists() and out.with_name("l.gt.hdf5").exists()
    assert not list(tmp_path.glob(".*.tmp"))  # atomic: no temporary files left
    r = runner.invoke(app, ["sim", "replay", str(out)])
    assert r.exit_code == 0, r.output
