"""LeRobot specifics: v2.1 input, cameras, key names, stats, and LeRobot's own loader on our output."""

from __future__ import annotations

import json
import os
from dataclasses import replace
from pathlib import Path

import lerobot_helpers
import numpy as np
import pytest
from format_helpers import make_dataset  # noqa: F401

from s2i.episode import HIGH, LOW, Annotation
from s2i.formats import get_format, open_dataset
from s2i.formats.lerobot import ACTION_ORIGINAL
from s2i_eval.testing.datasets import CAMERA, synthetic_episodes

pytest.importorskip("pyarrow")
os.environ.setdefault("HF_HUB_OFFLINE", "1")  # LeRobot must load local folders without the hub
CAM = "observation.images.agentview"


def _annotation(ep) -> Annotation:
    t = ep.length
    return Annotation(boundaries=np.array([0, 4, t]), quality=np.array([HIGH, LOW], np.int8),
                      score=np.array([0.9, 0.1], np.float32), actions=np.clip(ep.actions * 0.5 + 0.1, -1, 1),
                      kept=np.arange(t) % 2 == 0)


def _write(made, out, relabel: str = "episode_1", images=()):
    keys = replace(made.keys, images=tuple(images))
    with open_dataset(made.path, keys=keys) as src:
        ep = src.load(relabel)
        ann = _annotation(ep)
        get_format("lerobot").write(src, out, {relabel: ann}, metadata={"seed": 0})
    return ep, ann


@pytest.mark.parametrize("feature", ["image", "video"])
@pytest.mark.parametrize("version", ["v2.1", "v3.0"])
def test_cameras_decode_and_survive_the_rewrite(make_dataset, tmp_path, version, feature):
    pytest.importorskip("av")
    made = make_dataset("lerobot", episodes=synthetic_episodes(image_size=16), version=version, image_feature=feature)
    out = tmp_path / "out"
    _write(made, out)
    assert json.loads((out / "meta/info.json").read_text())["codebase_version"] == "v3.0"
    keys = replace(made.keys, images=(CAM,))
    with open_dataset(made.path, keys=keys) as a, open_dataset(out, keys=keys) as b:
        for name, truth in zip(a.names, made.episodes):
            frames = a.load(name).images[CAM]
            # PNG is lossless; the test videos are near-lossless and in the right order (frames differ by 8).
            assert np.abs(frames.astype(int) - truth[CAMERA]).max() <= (0 if feature == "image" else 7)
            np.testing.assert_array_equal(b.load(name).images[CAM], frames)


def test_dimension_names_and_bare_observation_names(make_dataset):
    made = make_dataset("lerobot")
    keys = replace(made.keys, eef_pos="observation.state[x,y,z]", gripper="state[finger_l]")
    with open_dataset(made.path, keys=keys) as r:
        ep = r.load("episode_0")
    np.testing.assert_allclose(ep.eef_pos, made.episodes[0]["robot0_eef_pos"].astype(np.float32))
    assert ep.gripper.shape == (len(ep.actions), 1)


def test_stats_and_episode_metadata(make_dataset, tmp_path):
    made = make_dataset("lerobot")
    out = tmp_path / "out"
    ep, ann = _write(made, out)
    stats = json.loads((out / "meta/stats.json").read_text())
    src_stats = json.loads((made.path / "meta/stats.json").read_text())
    assert {ACTION_ORIGINAL, "s2i_quality", "s2i_kept", "s2i_weight", "s2i_score"} <= set(stats)
    assert stats["observation.state"] == src_stats["observation.state"]  # untouched features keep theirs
    np.testing.assert_allclose(stats[ACTION_ORIGINAL]["min"], src_stats["action"]["min"], atol=1e-6)
    assert stats["action"]["min"] != src_stats["action"]["min"]  # relabeled: recomputed
    info = json.loads((out / "meta/info.json").read_text())
    assert info["features"][ACTION_ORIGINAL]["shape"] == info["features"]["action"]["shape"]
    assert (out / "meta/s2i.json").is_file() and (out / "README.md").is_file()


@pytest.mark.parametrize("meta_rows", [1000, 2])  # 2: meta/episodes in two files
def test_lerobot_dataset_loads_our_output(make_dataset, tmp_path, monkeypatch, meta_rows):
    lerobot_dataset = lerobot_helpers.require("lerobot.datasets.lerobot_dataset")
    from lerobot.datasets.utils import dataset_to_policy_features

    from s2i.formats import lerobot_write

    made = make_dataset("lerobot", episodes=synthetic_episodes(image_size=16), image_feature="image")
    out = tmp_path / "out"
    monkeypatch.setattr(lerobot_write._EpisodeFiles, "ROWS", meta_rows)
    ep, ann = _write(made, out)
    assert len(list((out / "meta/episodes").glob("*/*.parquet"))) == (1 if meta_rows > 3 else 2)
    ds = lerobot_dataset.LeRobotDataset("local/s2i_out", root=out)
    assert ds.num_episodes == 3 and len(ds) == sum(len(e["actions"]) for e in made.episodes)
    start = len(made.episodes[0]["actions"])  # episode_1's first frame
    for t in (0, 5):
        item = ds[start + t]
        assert int(item["episode_index"]) == 1
        np.testing.assert_allclose(item["action"].numpy(), ann.actions[t], atol=1e-6)
        np.testing.assert_allclose(item[ACTION_ORIGINAL].numpy(), ep.actions[t], atol=1e-6)
        assert int(item["s2i_quality"]) == (HIGH if t < 4 else LOW) and bool(item["s2i_kept"]) == (t % 2 == 0)
        assert item[CAM].shape == (3, 16, 16)
    assert int(ds[0]["s2i_segment_index"]) == -1  # not annotated
    # s2i's features stay out of what LeRobot policies take as inputs and actions.
    policy = dataset_to_policy_features(ds.meta.features)
    assert not any(k.startswith("s2i_") for k in policy) and "action" in policy


@pytest.mark.parametrize("version", ["v2.1", "v3.0"])
def test_lerobot_decodes_the_videos_of_our_output(make_dataset, tmp_path, version):
    lerobot_dataset = lerobot_helpers.require("lerobot.datasets.lerobot_dataset")
    pytest.importorskip("av")
    # v3.0 input: two episodes per MP4, located by timestamps; v2.1: one MP4 per episode.
    made = make_dataset("lerobot", episodes=synthetic_episodes(image_size=16), version=version, image_feature="video")
    out = tmp_path / "out"
    _, ann = _write(made, out)
    backend = lerobot_helpers.video_backend()
    ds = lerobot_dataset.LeRobotDataset("local/s2i_out", root=out, video_backend=backend)
    assert ds.num_episodes == 3 and ds.meta.video_keys == [CAM]
    assert "s2i_quality" in ds.hf_dataset.column_names
    start = 0
    for i, truth in enumerate(made.episodes):
        for t in (0, len(truth["actions"]) // 2, len(truth["actions"]) - 1):  # first, middle, last frame
            item = ds[start + t]
            assert int(item["episode_index"]) == i and int(item["frame_index"]) == t
            frame = (item[CAM].permute(1, 2, 0).numpy() * 255).round().astype(int)  # (C, H, W) in [0, 1]
            # Frames differ by 8 grey levels: off by one frame would exceed this.
            assert np.abs(frame - truth[CAMERA][t]).max() <= 7, (backend, i, t)
            if i == 1:
                np.testing.assert_allclose(item["action"].numpy(), ann.actions[t], atol=1e-6)
        start += len(truth["actions"])


def test_episodes_share_row_groups_and_the_data_does_not_depend_on_their_size(make_dataset, tmp_path, monkeypatch):
    # One row group per episode made the parquet writer's footer (held in memory until close)
    # grow with the episodes per file; the grouping must not change a single value.
    import pyarrow.parquet as pq

    from s2i.formats import lerobot_write

    made = make_dataset("lerobot")
    default, tables, groups = lerobot_write.ROW_GROUP_ROWS, {}, {}
    for rows in (default, 1, 25):
        monkeypatch.setattr(lerobot_write, "ROW_GROUP_ROWS", rows)
        out = tmp_path / f"out{rows}"
        _write(made, out)
        files = sorted((out / "data").glob("*/*.parquet"))
        tables[rows] = [pq.read_table(f) for f in files]
        groups[rows] = sum(pq.ParquetFile(f).num_row_groups for f in files)
    n_eps = len(made.episodes)
    assert groups[default] == 1 and groups[1] == n_eps
    assert 1 < groups[25] < n_eps, "the test episodes must span more than one group of 25 rows"
    for rows in (1, 25):
        assert len(tables[rows]) == len(tables[default])
        for a, b in zip(tables[rows], tables[default]):
            assert a.equals(b)


@pytest.mark.parametrize("with_nan", [False, True])
def test_episode_stats_match_a_per_column_reference(with_nan):
    from s2i.formats.lerobot_stats import QUANTILES, feature_stats

    rng = np.random.default_rng(3)
    v = rng.normal(size=(37, 4)) * np.array([1.0, 10.0, 0.1, 3.0]) + np.array([0.0, 5.0, -2.0, 1e3])
    if with_nan:
        v[rng.random(v.shape) < 0.2] = np.nan
        v[:, 2] = np.nan  # no finite value at all: 0
    got = feature_stats(v)
    for j in range(v.shape[1]):
        x = v[np.isfinite(v[:, j]), j]
        want = ({"min": x.min(), "max": x.max(), "mean": x.mean(), "std": x.std(),
                 **{k: np.quantile(x, q) for k, q in QUANTILES.items()}} if x.size else
                dict.fromkeys(["min", "max", "mean", "std", *QUANTILES], 0.0))
        for k, w in want.items():
            assert got[k][j] == pytest.approx(w, rel=1e-12, abs=1e-12), (k, j)
    assert got["count"] == [37]


@pytest.mark.parametrize("meta_groups", [None, 3])
def test_episode_stats_stream_equals_the_whole_table(tmp_path, monkeypatch, meta_groups):
    """The reader streams the source's per-episode stats in row groups and slices; every episode's
    values must come out as the whole ``meta/episodes`` table holds them, missing ones left out."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    from s2i.formats import lerobot
    from s2i_eval.testing.datasets import write_lerobot

    path = write_lerobot(tmp_path / "src", synthetic_episodes(lengths=(6, 7, 8, 9, 10, 11, 12)),
                         meta_row_group_rows=meta_groups)
    (f,) = sorted((path / "meta" / "episodes").glob("*/*.parquet"))
    tbl = pq.read_table(f)
    col = "stats/observation.state/mean"
    marked = [None if i == 4 else [float(i) + 0.5] * 9 for i in range(tbl.num_rows)]  # episode 4: no stats
    tbl = tbl.set_column(tbl.schema.get_field_index(col), col, pa.array(marked, type=tbl.schema.field(col).type))
    pq.write_table(tbl, f, row_group_size=meta_groups or tbl.num_rows)
    monkeypatch.setattr(lerobot.LeRobotReader, "STATS_ROWS", 2)
    expect = {}
    for row in tbl.to_pylist():
        stats = {}
        for key, value in row.items():
            if key.startswith("stats/") and value is not None:
                feat, stat = key[len("stats/"):].rsplit("/", 1)
                stats.setdefault(feat, {})[stat] = value
        expect[row["episode_index"]] = stats
    with open_dataset(path) as r:
        got = dict(r.iter_episode_stats())
    assert got == expect
    assert got[3]["observation.state"]["mean"] == [3.5] * 9 and "mean" not in got[4]["observation.state"]
    assert pq.ParquetFile(f).num_row_groups == (3 if meta_groups else 1)


def _open_paths() -> set[str]:
    fds = "/proc/self/fd"
    return {os.path.realpath(os.path.join(fds, fd)) for fd in os.listdir(fds)}


@pytest.mark.skipif(not os.path.isdir("/proc/self/fd"), reason="lists open files through /proc")
def test_episode_stats_stream_closes_the_meta_files_and_removes_its_copy(tmp_path, monkeypatch):
    """While the writer walks the stats, no meta/episodes file stays open (its parsed footer is what
    held the memory), the temporary copy lives outside the dataset, and it is gone once the stream
    is dropped half-way or runs to its end."""
    import tempfile

    from s2i_eval.testing.datasets import write_lerobot

    path = write_lerobot(tmp_path / "src", synthetic_episodes(lengths=(6, 7, 8, 9, 10)), meta_row_group_rows=2)
    before = sorted((p.relative_to(path), p.read_bytes()) for p in path.rglob("*") if p.is_file())
    scratch = tmp_path / "tmp"
    scratch.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(scratch))
    meta = os.path.realpath(path / "meta" / "episodes")
    with open_dataset(path) as r:
        for stop_after in (1, None):
            stream = r.iter_episode_stats()
            got = [next(stream)]
            assert not [p for p in _open_paths() if p.startswith(meta)]
            (copy,) = scratch.iterdir()
            assert copy.name.startswith("s2i-lerobot-stats-") and any(copy.iterdir())
            if stop_after is None:
                got += list(stream)
                assert [ep for ep, _ in got] == [0, 1, 2, 3, 4]
            stream.close()
            assert not any(scratch.iterdir())
    assert sorted((p.relative_to(path), p.read_bytes()) for p in path.rglob("*") if p.is_file()) == before


def test_the_writers_stats_copy_lies_inside_its_temporary_output(tmp_path, monkeypatch):
    """The writer's copy of the source's stats lives in its own temporary output folder, never in the
    system's temporary folder, which a killed process (SIGKILL) would leave it in; the finished
    dataset does not hold it."""
    import tempfile

    from s2i.formats import lerobot
    from s2i.io.atomic import temporaries_of
    from s2i_eval.testing.datasets import write_lerobot

    path = write_lerobot(tmp_path / "src", synthetic_episodes(lengths=(6, 7, 8)), meta_row_group_rows=2)
    scratch = tmp_path / "system-tmp"
    scratch.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(scratch))
    out, seen = tmp_path / "out", []
    real = lerobot.LeRobotReader._copy_stats

    def copy_stats(self, f, dest):
        seen.append((Path(dest), list(scratch.iterdir()), temporaries_of(out)))
        return real(self, f, dest)

    monkeypatch.setattr(lerobot.LeRobotReader, "_copy_stats", copy_stats)
    with open_dataset(path) as src:
        get_format("lerobot").write(src, out, {}, metadata={"seed": 0})
    assert seen
    for dest, in_scratch, temporaries in seen:
        assert in_scratch == [] and len(temporaries) == 1 and temporaries[0] in dest.parents, (dest, temporaries)
    assert not list(scratch.iterdir()) and not list(out.rglob("*stats-*"))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out", "src", "system-tmp"]
