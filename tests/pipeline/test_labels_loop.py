"""The labels loop end to end: a run asks, a person answers in labels.json, the refit obeys and learns."""

from __future__ import annotations

import json

import h5py
import numpy as np
import pytest
from typer.testing import CliRunner

from factories import make_robomimic, sha256
from s2i.cli.main import app

pytest.importorskip("torch")
runner = CliRunner()
FAST = ["--num-positive", "30", "--num-negative", "30", "--epochs", "1", "-q", "--no-report"]


def run(*args):
    return runner.invoke(app, ["run", *map(str, args)])


@pytest.fixture
def data(tmp_path):
    mixed = make_robomimic(tmp_path / "mixed.hdf5", n=6, length=60, seed=1)
    expert = make_robomimic(tmp_path / "expert.hdf5", n=2, length=60, seed=2)
    return mixed, expert


def _segments(run_dir):
    return {(d["name"], s["start"], s["stop"]): s for d in json.loads((run_dir / "summary.json").read_text())["demos"]
            for s in d["segments"]}


def _index(segs, demo, start) -> int:
    """A segment's index in its demo."""
    return sorted(st for d, st, _ in segs if d == demo).index(start)


def _ratios(mixed, expert) -> dict:
    """(demo, segment index) -> roughness ratio against the expert demos, computed here."""
    from s2i.formats import open_dataset
    from s2i.segmentation import segment_episode, segments_of
    from s2i.selection.smoothness import RoughnessReference

    with open_dataset(expert) as r:
        ref = RoughnessReference.fit([s for ep in r.episodes() for s in segments_of(ep, segment_episode(ep))])
    out = {}
    with open_dataset(mixed) as r:
        for ep in r.episodes():
            segs = segments_of(ep, segment_episode(ep))
            out.update({(ep.name, i): x for i, x in enumerate(ref.ratio(segs))})
    return out


def test_run_asks_query_skips_the_answered_and_the_refit_keeps_every_label(tmp_path, data):
    mixed, expert = data
    r = run(mixed, "--expert", expert, "-o", tmp_path / "a.hdf5", "--queries", "4", *FAST)
    assert r.exit_code == 0, r.output
    first = tmp_path / "a_s2i"
    queries = json.loads((first / "queries.json").read_text())["queries"]
    assert len(queries) == 4 and len({(q["demo"], q["start"]) for q in queries}) == 4
    assert all(set(q) == {"demo", "start", "end", "score", "reason"} for q in queries)
    segs = _segments(first)
    assert all((q["demo"], q["start"], q["end"]) in segs for q in queries)
    # each segment's roughness ratio is stored beside its representation, as the check computes it
    ratio = _ratios(mixed, expert)
    with np.load(first / "representations.npz") as f:
        mixed_rows = f["kind"].astype(str) == "mixed"
        stored = dict(zip(zip(f["episode"][mixed_rows].astype(str), f["segment"][mixed_rows].tolist()), f["roughness"]))
    assert len(stored) == len(segs) == len(ratio)
    for key, r in ratio.items():
        assert stored[key] == pytest.approx(r, rel=1e-12)
    # the questions: flagged segments first, the smoothest first
    flagged = [segs[(q["demo"], q["start"], q["end"])]["quality"] == 0 for q in queries]
    assert flagged == sorted(flagged, reverse=True)
    rough = [stored[(q["demo"], _index(segs, q["demo"], q["start"]))] for q, fl in zip(queries, flagged) if fl]
    assert rough == sorted(rough)
    # A person answers the first two, against the vote: a labeled segment keeps its label.
    answers = [{"demo": q["demo"], "start": q["start"], "end": q["end"],
                "quality": "low" if segs[(q["demo"], q["start"], q["end"])]["quality"] == 1 else "high"}
               for q in queries[:2]]
    (first / "labels.json").write_text(json.dumps({"labels": answers}))
    # `s2i query` lists the next ones without refitting, never an answered one
    r = runner.invoke(app, ["query", str(first), "-n", "3"])
    assert r.exit_code == 0, r.output
    again = json.loads((first / "queries.json").read_text())["queries"]
    answered = {(a["demo"], a["start"]) for a in answers}
    assert len(again) == 3 and not answered & {(q["demo"], q["start"]) for q in again}
    before = sha256(first / "labels.json")
    r = run(mixed, "--expert", expert, "-o", tmp_path / "b.hdf5", "--labels", first / "labels.json", "--queries", "2", *FAST)
    assert r.exit_code == 0, r.output
    assert sha256(first / "labels.json") == before  # an input: never written
    second = tmp_path / "b_s2i"
    summary = json.loads((second / "summary.json").read_text())
    segs2 = _segments(second)
    for a in answers:
        seg = segs2[(a["demo"], a["start"], a["end"])]
        assert seg["quality"] == (1 if a["quality"] == "high" else 0) and seg["source"] == "user"
    assert sum(s["source"] == "user" for s in segs2.values()) == 2
    lab = summary["labels"]
    assert lab["entries"] == 2 and lab["labeled_segments"] == 2
    assert lab["unlabeled_compared_with_previous_run"] == len(segs2) - 2
    assert 0 <= lab["unlabeled_votes_changed"] <= lab["unlabeled_compared_with_previous_run"]
    # the output's annotation agrees, and records the labels; the run folder keeps them
    with h5py.File(tmp_path / "b.hdf5", "r") as f:
        meta = json.loads(f["data"].attrs["s2i"])
        for a in answers:
            q = f["data"][a["demo"]]["s2i_quality"][a["start"]:a["end"]]
            assert np.all(q == (1 if a["quality"] == "high" else 0))
    assert meta["labels"] == answers
    assert json.loads((second / "labels.json").read_text())["labels"] == answers
    assert not answered & {(q["demo"], q["start"]) for q in json.loads((second / "queries.json").read_text())["queries"]}
    # the run folder's config reruns with the same labels
    assert "labels.json" in (second / "config.toml").read_text()


@pytest.mark.parametrize("entry, message", [
    ({"demo": "demo_9", "start": 0, "end": 5, "quality": "low"}, "names demo 'demo_9', which this run does not process"),
    ({"demo": "demo_0", "start": 0, "end": 500, "quality": "low"}, "ends at step 500, past the end of demo_0"),
    ({"demo": "demo_0", "start": 0, "end": 5, "quality": "meh"}, "quality must be 'high' or 'low'"),
])
def test_a_bad_labels_file_is_one_error_and_nothing_written(tmp_path, data, entry, message):
    mixed, expert = data
    labels = tmp_path / "labels.json"
    labels.write_text(json.dumps({"labels": [entry]}))
    out = tmp_path / "o.hdf5"
    r = run(mixed, "--expert", expert, "-o", out, "--labels", labels, *FAST)
    errors = [x for x in r.output.splitlines() if x.startswith("error:")]
    assert r.exit_code == 2 and len(errors) == 1 and message in errors[0], r.output
    assert not out.exists() and not (tmp_path / "o_s2i").exists()


def test_labels_and_a_checkpoint_are_not_mixed(tmp_path, data):
    mixed, expert = data
    labels = tmp_path / "labels.json"
    labels.write_text(json.dumps({"labels": [{"demo": "demo_0", "start": 0, "end": 30, "quality": "low"}]}))
    r = run(mixed, "--expert", expert, "-o", tmp_path / "o.hdf5", "--labels", labels, "--checkpoint",
            tmp_path / "m.pt", *FAST)
    assert r.exit_code == 2 and "not both" in r.output


def test_a_refit_cannot_overwrite_the_run_folder_that_holds_its_labels(tmp_path, data):
    # The labels file is an input: --overwrite of the run it lies in would delete it mid-run.
    mixed, expert = data
    out = tmp_path / "o.hdf5"
    assert run(mixed, "--expert", expert, "-o", out, *FAST).exit_code == 0
    labels = tmp_path / "o_s2i" / "labels.json"
    labels.write_text(json.dumps({"labels": [{"demo": "demo_0", "start": 0, "end": 30, "quality": "low"}]}))
    before = {p.name: sha256(p) for p in [out, *(tmp_path / "o_s2i").iterdir()] if p.is_file()}
    r = run(mixed, "--expert", expert, "-o", out, "--labels", labels, "--overwrite", *FAST)
    errors = [x for x in r.output.splitlines() if x.startswith("error:")]
    assert r.exit_code == 2 and len(errors) == 1 and "labels.json" in errors[0], r.output
    assert {p.name: sha256(p) for p in [out, *(tmp_path / "o_s2i").iterdir()] if p.is_file()} == before
