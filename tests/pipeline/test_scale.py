"""Datasets bigger than one process: streaming, worker pools, faults.

* A pool of 2 workers writes the same bytes as one process, for optimize, segment and run.
* A worker that dies mid-run gives one clear error and leaves no output and no temporaries.
* Memory does not grow with the dataset: optimizing 6x more demos does not raise the peak.
* The streamed run-folder files equal what one in-memory dump writes.
"""

from __future__ import annotations

import json
import math
import tracemalloc
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from factories import make_robomimic, sha256
from formats.format_helpers import checksum  # tests/ is on sys.path (conftest)
from s2i.annotate import RunConfig
from s2i.cli.main import app
from s2i.commands import optimize_dataset, segment_dataset
from s2i.engine import resolve_workers, shards
from s2i.errors import ConfigError, DataError, WorkerError
from s2i_eval.testing import datasets as synthetic
from s2i.outputs import _dump_with_list

FAST = ["--num-positive", "8", "--num-negative", "8", "--epochs", "1", "--backbone", "small",
        "--image-size", "32", "-q", "--no-report"]


@pytest.fixture
def mixed(tmp_path: Path) -> Path:
    work = tmp_path / "work"
    work.mkdir()
    return make_robomimic(work / "mixed.hdf5", n=8, length=60, seed=1)


def listing(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.iterdir())


def test_shards_cover_the_names_in_order():
    names = [f"d{i}" for i in range(70)]
    parts = shards(names, 2)
    assert [n for p in parts for n in p] == names
    assert len(parts[0]) == math.ceil(70 / 8) and max(map(len, shards(names * 100, 2))) == 32
    assert resolve_workers(None, 10) == 1 and resolve_workers(3, 10) == 3
    with pytest.raises(ConfigError, match="--workers"):
        resolve_workers(0, 10)


def test_two_workers_write_the_same_bytes_as_one(tmp_path, mixed):
    work = mixed.parent
    outs = {}
    for w in (1, 2):
        report = optimize_dataset(mixed, work / f"opt{w}.hdf5", RunConfig(), workers=w)
        assert report["workers"] == w and report["demos"] == 8
        outs[w] = sha256(work / f"opt{w}.hdf5")
    assert outs[1] == outs[2]
    # a columnar format, where every episode lands in one shared array
    store = synthetic.write_zarr(tmp_path / "syn_zarr", synthetic.synthetic_episodes([30, 41, 25, 37, 50], seed=4))
    cfg = RunConfig()
    for w in (1, 2):
        segment_dataset(store, tmp_path / f"seg{w}_zarr", cfg, workers=w)
    assert checksum(tmp_path / "seg1_zarr") == checksum(tmp_path / "seg2_zarr")


def test_run_with_two_workers_writes_the_same_dataset_and_records(tmp_path, mixed):
    pytest.importorskip("torch")
    work = mixed.parent
    expert = make_robomimic(work / "expert.hdf5", n=3, length=60, seed=2)
    runner = CliRunner()
    for w in (1, 2):
        r = runner.invoke(app, ["run", str(mixed), "--expert", str(expert), "-o", str(work / f"run{w}.hdf5"),
                                "--workers", str(w), *FAST])
        assert r.exit_code == 0, r.output
    assert sha256(work / "run1.hdf5") == sha256(work / "run2.hdf5")
    assert (work / "run1_s2i" / "demo_scores.csv").read_bytes() == (work / "run2_s2i" / "demo_scores.csv").read_bytes()
    s1, s2 = (json.loads((work / f"run{w}_s2i" / "summary.json").read_text()) for w in (1, 2))
    for s in (s1, s2):
        for k in ("timings_s", "output"):
            s.pop(k)
    assert s1 == s2 and len(s1["demos"]) == 8
    z1, z2 = (np.load(work / f"run{w}_s2i" / "representations.npz") for w in (1, 2))
    for key in ("z", "kind", "episode", "segment"):
        np.testing.assert_array_equal(z1[key], z2[key])
    assert (z1["kind"] == "mixed").sum() == s1["counts"]["segments"]


def test_a_worker_that_dies_leaves_nothing_behind(mixed, monkeypatch):
    import scale_helpers

    from s2i import engine

    work = mixed.parent
    before = checksum(mixed)
    monkeypatch.setattr(engine, "run_shard", scale_helpers.dying_shard)
    with pytest.raises(WorkerError, match="worker process stopped unexpectedly.*nothing was written"):
        optimize_dataset(mixed, work / "out.hdf5", RunConfig(), workers=2)
    assert listing(work) == ["mixed.hdf5"] and checksum(mixed) == before
    # the same through the CLI: one error line, exit code 2
    r = CliRunner().invoke(app, ["optimize", str(mixed), "-o", str(work / "out.hdf5"), "--workers", "2", "-q"])
    errors = [ln for ln in r.output.splitlines() if ln.startswith("error:")]
    assert r.exit_code == 2 and len(errors) == 1 and "worker" in errors[0], r.output
    assert listing(work) == ["mixed.hdf5"]


def test_bad_data_in_a_worker_is_the_same_clear_error(tmp_path):
    import h5py

    work = tmp_path / "work"
    work.mkdir()
    path = make_robomimic(work / "mixed.hdf5", n=8, length=60, seed=1)
    with h5py.File(path, "r+") as f:
        f["data/demo_6/obs/robot0_eef_pos"][7, 1] = np.nan
    with pytest.raises(DataError, match="demo_6.*NaN|NaN.*demo_6"):
        optimize_dataset(path, work / "out.hdf5", RunConfig(), workers=2)
    assert listing(work) == ["mixed.hdf5"]


def _peak_bytes(path: Path, out: Path, **kwargs) -> int:
    tracemalloc.start()
    try:
        optimize_dataset(path, out, RunConfig(), workers=1, **kwargs)
        return tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()


def test_memory_does_not_grow_with_the_dataset(tmp_path):
    # 6x the demos: one annotation (a few arrays of (T, 7)) is ~40 KB here, so a writer or tally
    # that kept every episode's would add ~2 MB on top of a ~1 MB streaming peak.
    small = make_robomimic(tmp_path / "small.hdf5", n=10, length=300, seed=3)
    large = make_robomimic(tmp_path / "large.hdf5", n=60, length=300, seed=3)
    _peak_bytes(small, tmp_path / "warm.hdf5")  # first-call imports and caches
    p_small = _peak_bytes(small, tmp_path / "s.hdf5")
    p_large = _peak_bytes(large, tmp_path / "l.hdf5")
    assert p_large < 1.3 * p_small, (p_small, p_large)


def test_lerobot_writer_memory_does_not_grow_with_the_episodes(tmp_path, monkeypatch):
    # Per episode the writer makes a meta/episodes row and reads the source's stats (~10-30 KB
    # each as Python objects): with 5 rows per file and per read, 6x the episodes must stay
    # within 1.3x the peak (holding every row, or every source stat, gives ~1.5x and ~2.6x here).
    from s2i.formats import lerobot, lerobot_write

    monkeypatch.setattr(lerobot_write._EpisodeFiles, "ROWS", 5)
    monkeypatch.setattr(lerobot.LeRobotReader, "STATS_ROWS", 5)
    keys = synthetic.KEYMAPS["lerobot"]
    small = synthetic.write_lerobot(tmp_path / "small", synthetic.synthetic_episodes([300] * 10, seed=3))
    large = synthetic.write_lerobot(tmp_path / "large", synthetic.synthetic_episodes([300] * 60, seed=3))
    _peak_bytes(small, tmp_path / "warm_lerobot", keys=keys)
    p_small = _peak_bytes(small, tmp_path / "s_lerobot", keys=keys)
    p_large = _peak_bytes(large, tmp_path / "l_lerobot", keys=keys)
    assert p_large < 1.3 * p_small, (p_small, p_large)


@pytest.mark.parametrize("n_items, tail", [(0, {"keys": {"a": 1}}), (3, {"keys": {"a": [1, 2]}}), (2, {})])
def test_streamed_summary_equals_one_dump(tmp_path, n_items, tail):
    import textwrap

    head = {"input": "x", "counts": {"demos": n_items}, "high_share": float("nan"), "list": [1, {"b": None}]}
    items = [{"name": f"d{i}", "score": [0.5, float("nan")], "segments": [{"start": 0}] * i} for i in range(n_items)]
    part = tmp_path / "items.part"
    part.write_text(",\n".join(textwrap.indent(json.dumps(d, indent=1, allow_nan=True), "  ") for d in items))
    _dump_with_list(tmp_path / "s.json", head, "demos", part, n_items, tail)
    expected = json.dumps({**head, "demos": items, **tail}, indent=1, allow_nan=True)
    assert (tmp_path / "s.json").read_text() == expected


def test_lerobot_meta_episodes_in_several_files_hold_the_same_table_and_stats(tmp_path, monkeypatch):
    # The writer streams meta/episodes into files of ROWS episodes each (so its memory does not
    # grow with the dataset): any file size must give the rows and stats.json one file would.
    import pyarrow as pa
    import pyarrow.parquet as pq

    from s2i.formats import lerobot_write

    src = synthetic.write_lerobot(tmp_path / "in_lerobot", synthetic.synthetic_episodes([30, 41, 25, 37, 50], seed=4))
    keys = synthetic.KEYMAPS["lerobot"]
    optimize_dataset(src, tmp_path / "one_lerobot", RunConfig(), keys=keys)
    monkeypatch.setattr(lerobot_write._EpisodeFiles, "ROWS", 2)
    optimize_dataset(src, tmp_path / "split_lerobot", RunConfig(), keys=keys)

    def meta(root: Path) -> tuple[list[str], "pa.Table"]:
        files = sorted((root / "meta/episodes").glob("*/*.parquet"))
        return [f.name for f in files], pa.concat_tables([pq.read_table(f) for f in files])

    names_one, one = meta(tmp_path / "one_lerobot")
    names_split, split = meta(tmp_path / "split_lerobot")
    assert names_one == ["file-000.parquet"] and names_split == ["file-000.parquet", "file-001.parquet", "file-002.parquet"]
    where = ["meta/episodes/chunk_index", "meta/episodes/file_index"]
    assert split.column(where[1]).to_pylist() == [0, 0, 1, 1, 2] and set(split.column(where[0]).to_pylist()) == {0}
    assert split.drop_columns(where).equals(one.drop_columns(where))
    s_one = json.loads((tmp_path / "one_lerobot/meta/stats.json").read_text())
    s_split = json.loads((tmp_path / "split_lerobot/meta/stats.json").read_text())
    assert s_one.keys() == s_split.keys()
    for key in s_one:
        for stat in s_one[key]:
            np.testing.assert_allclose(s_split[key][stat], s_one[key][stat], rtol=1e-12, atol=1e-12, err_msg=f"{key}/{stat}")


def test_lerobot_meta_episode_files_roll_over_into_chunks(tmp_path, monkeypatch):
    import pyarrow.parquet as pq

    from s2i.formats import lerobot_write

    monkeypatch.setattr(lerobot_write._EpisodeFiles, "ROWS", 2)
    files = lerobot_write._EpisodeFiles(tmp_path, chunks_size=2)
    where = []
    for i in range(7):
        where.append(files.location(files.n))
        files.append({"episode_index": i, "stats/x/mean": [float(i)]})
    files.close()
    assert where == [(0, 0), (0, 0), (0, 1), (0, 1), (1, 0), (1, 0), (1, 1)]
    for i, (c, f) in enumerate(where):
        rows = pq.read_table(tmp_path / f"meta/episodes/chunk-{c:03d}/file-{f:03d}.parquet").to_pylist()
        assert {"episode_index": i, "stats/x/mean": [float(i)]} in rows


def test_lerobot_meta_episode_files_share_the_first_files_schema(tmp_path, monkeypatch):
    # LeRobot loads every meta/episodes file as one table: a later file whose rows lack a
    # column gets it as nulls of the same type; one with a column the first lacked is refused.
    import pyarrow.parquet as pq

    from s2i.formats import lerobot_write

    monkeypatch.setattr(lerobot_write._EpisodeFiles, "ROWS", 2)
    files = lerobot_write._EpisodeFiles(tmp_path, chunks_size=1000)
    for row in ({"a": 1, "b": [0.5]}, {"a": 2, "b": [1.5]}, {"a": 3}):
        files.append(row)
    files.close()
    first, second = (pq.read_table(tmp_path / f"meta/episodes/chunk-000/file-00{i}.parquet") for i in (0, 1))
    assert second.schema.equals(first.schema) and second.to_pylist() == [{"a": 3, "b": None}]
    files = lerobot_write._EpisodeFiles(tmp_path / "bad", chunks_size=1000)
    with pytest.raises(DataError, match="other metadata or stats"):
        for row in ({"a": 1}, {"a": 2}, {"a": 3, "new": 1.0}):
            files.append(row)
        files.close()


def test_running_stats_equal_the_two_pass_aggregate():
    # reference: aggregate_stats over the list of every episode's stats (two-pass pooled variance)
    from s2i.formats.lerobot_stats import RunningStats as _RunningStats, aggregate_stats, feature_stats

    rng = np.random.default_rng(0)
    eps = [feature_stats(rng.normal(loc=rng.uniform(-3, 3, 4), scale=rng.uniform(0.01, 2, 4), size=(n, 4)) + 1e3)
           for n in (3, 40, 1, 17, 250)]
    acc = _RunningStats()
    for st in eps:
        acc.add(st)
    ref, got = aggregate_stats(eps), acc.result(len(eps))
    assert got.keys() == ref.keys()
    for k in ref:
        np.testing.assert_allclose(got[k], ref[k], rtol=1e-10, err_msg=k)
    assert acc.result(len(eps) + 1) is None  # an episode without stats: no dataset stats
    partial = _RunningStats()
    for i, st in enumerate(eps):
        partial.add({k: v for k, v in st.items() if not (i == 2 and k == "q10")})
    assert "q10" not in partial.result(len(eps)) and "q90" in partial.result(len(eps))


def test_run_on_a_columnar_format_records_every_demo(tmp_path):
    # Writers that walk the source's episodes (zarr, LeRobot, npz) need not exhaust the stream of
    # annotations; the run must still record every demo and the time spent.
    pytest.importorskip("torch")
    store = synthetic.write_zarr(tmp_path / "in_zarr", synthetic.synthetic_episodes([40, 55, 33, 61, 47], seed=3))
    r = CliRunner().invoke(app, ["run", str(store), "--expert-demos", "episode_0,episode_1", "-o", str(tmp_path / "out_zarr"),
                                 "--min-gap", "5", *FAST])
    assert r.exit_code == 0, r.output
    summary = json.loads((tmp_path / "out_zarr_s2i" / "summary.json").read_text())
    assert [d["name"] for d in summary["demos"]] == [f"episode_{i}" for i in range(5)]
    assert {"segment_select_optimize", "write"} <= set(summary["timings_s"])
