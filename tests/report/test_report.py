"""The report: its sections, what it says when parts are missing, agreement statistics, the CLI."""

from __future__ import annotations

import json
import re

import numpy as np
import pytest
from report_helpers import make_run_dir
from typer.testing import CliRunner

from s2i.errors import DataError

pytest.importorskip("matplotlib")
pytest.importorskip("sklearn")
from s2i.report import write_report  # noqa: E402
from s2i.report.agreement import agreement  # noqa: E402


def _images(page: str) -> list[str]:
    return re.findall(r'<img alt="([^"]*)" src="data:image/png;base64,', page)


@pytest.mark.parametrize("fmt", ["robomimic", "lerobot"])
def test_report_has_every_section(tmp_path, fmt):
    if fmt == "lerobot":
        pytest.importorskip("pyarrow")
    run_dir = make_run_dir(tmp_path, fmt=fmt)
    path = write_report(run_dir)
    assert path == run_dir / "report" / "index.html"
    page = path.read_text()
    alts = _images(page)
    assert any("timeline" in a for a in alts)
    assert "end-effector paths of low-quality segments" in alts
    assert "t-SNE of segment representations" in alts
    assert "Run summary" in page and "selection_fit" in page and "utilization" in page
    assert page.count("<tr><td") >= 6  # one row per demo
    assert 'class="note"' not in page  # everything was found
    if fmt == "robomimic":  # robomimic MH-style masks: the table shows the dataset's grades
        assert "dataset label" in page and "Spearman" in page and "worse" in page


def test_missing_parts_are_noted_not_fatal(tmp_path):
    run_dir = make_run_dir(tmp_path, with_representations=False)
    summary = json.loads((run_dir / "summary.json").read_text())
    summary["output"] = str(tmp_path / "moved_away.hdf5")
    (run_dir / "summary.json").write_text(json.dumps(summary))
    page = write_report(run_dir).read_text()
    assert "no representations.npz" in page and "cannot read the output dataset" in page
    assert any("timeline" in a for a in _images(page))


def test_rewriting_replaces_the_page(tmp_path):
    run_dir = make_run_dir(tmp_path, with_representations=False)
    first = write_report(run_dir).read_text()
    assert write_report(run_dir).read_text() == first  # deterministic
    assert [p.name for p in (run_dir / "report").iterdir()] == ["index.html"]  # no temp files left


def test_no_summary_is_a_clear_error(tmp_path):
    with pytest.raises(DataError, match="summary.json"):
        write_report(tmp_path)
    (tmp_path / "summary.json").write_text('{"demos": [{"name": "d"}]}')
    with pytest.raises(DataError, match="lacks length, segments"):
        write_report(tmp_path)


def test_agreement_statistics():
    labels = {"a": "better", "b": "better", "c": "okay", "d": "worse", "e": "worse", "f": "worse"}
    perfect = agreement({"a": 0.9, "b": 0.8, "c": 0.6, "d": 0.3, "e": 0.2, "f": 0.1}, labels)
    assert perfect.n == 6 and perfect.auc == 1.0 and perfect.accuracy == 1.0
    assert perfect.spearman == pytest.approx(0.9258, abs=1e-3)  # ties in the labels cap it below 1
    inverted = agreement({"a": 0.1, "b": 0.2, "c": 0.5, "d": 0.7, "e": 0.8, "f": np.nan}, labels)
    assert inverted.n == 5 and inverted.auc == 0.0 and inverted.spearman < -0.8
    assert agreement({"a": 0.5}, labels) is None


def test_cli_report_command(tmp_path):
    import typer

    from s2i.cli import report

    app = typer.Typer()
    report.register(app)
    app.command("noop")(lambda: None)  # two commands, so `report` stays a named sub-command
    run_dir = make_run_dir(tmp_path, with_representations=False)
    result = CliRunner().invoke(app, ["report", str(run_dir)])
    assert result.exit_code == 0, result.output
    assert result.output.strip().endswith("index.html")
    bad = CliRunner().invoke(app, ["report", str(tmp_path / "nowhere")])
    assert bad.exit_code == 2 and "nowhere does not exist; give the <OUT stem>_s2i/ folder" in bad.output
    (tmp_path / "empty").mkdir()
    bad = CliRunner().invoke(app, ["report", str(tmp_path / "empty")])
    assert bad.exit_code == 2 and "empty is not a finished run folder (no summary.json)" in bad.output
