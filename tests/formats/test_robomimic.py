import h5py
import numpy as np
import pytest

from factories import make_robomimic, sha256, synthetic_demo, write_robomimic
from s2i.episode import Annotation
from s2i.errors import DataError, FormatError
from s2i.formats import ORIGINAL_ACTIONS, QUALITY, get_format, open_dataset

OBS_KEYS = ["robot0_eef_pos", "robot0_eef_quat", "robot0_gripper_qpos", "object"]


def _sequence_dataset(path):
    ObsUtils = pytest.importorskip("robomimic.utils.obs_utils")
    from robomimic.utils.dataset import SequenceDataset

    ObsUtils.initialize_obs_utils_with_obs_specs({"obs": {"low_dim": OBS_KEYS}})
    return SequenceDataset(
        hdf5_path=str(path), obs_keys=OBS_KEYS, dataset_keys=("actions", "rewards", "dones"),
        load_next_obs=True, frame_stack=1, seq_length=10, pad_frame_stack=True, pad_seq_length=True,
        get_pad_mask=False, goal_mode=None, hdf5_cache_mode=None, hdf5_use_swmr=True,
        hdf5_normalize_obs=False, filter_by_attribute=None,
    )


def test_unchanged_round_trip_loads_in_robomimic_with_same_samples(tmp_path, tiny_hdf5):
    before = sha256(tiny_hdf5)
    out = tmp_path / "out.hdf5"
    with open_dataset(tiny_hdf5) as r:
        get_format("robomimic").write(r, out, {})
    assert sha256(tiny_hdf5) == before
    a, b = _sequence_dataset(tiny_hdf5), _sequence_dataset(out)
    assert len(a) == len(b) > 0
    for i in (0, len(a) // 2, len(a) - 1):
        sa, sb = a[i], b[i]
        np.testing.assert_array_equal(sa["actions"], sb["actions"])
        for k in OBS_KEYS:
            np.testing.assert_array_equal(sa["obs"][k], sb["obs"][k])


def test_annotated_output_keeps_everything_and_originals(tmp_path, tiny_hdf5):
    out = tmp_path / "out.hdf5"
    with open_dataset(tiny_hdf5) as r:
        ep = r.load("demo_1")
        new = ep.actions.copy()
        new[:, 0] = 0.5
        ann = Annotation(
            boundaries=np.array([0, 20, ep.length]), quality=np.array([1, 0], dtype=np.int8),
            score=np.array([0.9, 0.1], dtype=np.float32), actions=new, kept=np.ones(ep.length, bool),
        )
        get_format("robomimic").write(r, out, {"demo_1": ann}, {"note": "test"})
    with h5py.File(tiny_hdf5) as src, h5py.File(out) as dst:
        assert dict(src["data"].attrs)["env_args"] == dict(dst["data"].attrs)["env_args"]
        assert set(src["mask"]) <= set(dst["mask"])
        np.testing.assert_array_equal(dst["data/demo_1/actions"][:, 0], 0.5)
        np.testing.assert_array_equal(dst[f"data/demo_1/{ORIGINAL_ACTIONS}"][()], src["data/demo_1/actions"][()])
        np.testing.assert_array_equal(dst["data/demo_0/actions"][()], src["data/demo_0/actions"][()])
        assert dst[f"data/demo_1/{QUALITY}"][19] == 1 and dst[f"data/demo_1/{QUALITY}"][20] == 0
        for key in src["data/demo_1/next_obs"]:
            np.testing.assert_array_equal(dst[f"data/demo_1/next_obs/{key}"][()], src[f"data/demo_1/next_obs/{key}"][()])
        assert [n.decode() for n in dst["mask/s2i_low"][()]] == ["demo_1"]
    with open_dataset(out) as r2:
        back = r2.annotation("demo_1")
        np.testing.assert_array_equal(back.boundaries, [0, 20, 60])
        np.testing.assert_array_equal(back.quality, [1, 0])
        # s2i processes the originals when given its own output
        np.testing.assert_array_equal(r2.load("demo_1").actions, ep.actions)
    assert len(_sequence_dataset(out)) > 0


def test_reader_errors(tmp_path):
    txt = tmp_path / "x.hdf5"
    txt.write_text("not hdf5")
    with pytest.raises(FormatError, match="not"):
        open_dataset(txt)
    empty = tmp_path / "e.hdf5"
    with h5py.File(empty, "w") as f:
        f.create_group("other")
    with pytest.raises(DataError, match="no 'data' group"):
        open_dataset(empty)


@pytest.mark.parametrize(
    "mutate, message",
    [
        (lambda d: d.update(actions=d["actions"][:1], **{k: v[:1] for k, v in d.items() if k != "actions"}), "at least 2 steps"),
        (lambda d: d["actions"].__setitem__((3, 0), np.nan), "NaN"),
        (lambda d: d.update(actions=d["actions"][:-5]), "steps but actions have"),
    ],
)
def test_bad_demos_get_clear_errors(tmp_path, mutate, message):
    demo = synthetic_demo(np.random.default_rng(0))
    mutate(demo)
    path = write_robomimic(tmp_path / "bad.hdf5", [demo])
    with open_dataset(path) as r, pytest.raises(DataError, match=message):
        r.load("demo_0")


def test_missing_eef_key_names_available_keys(tmp_path):
    from s2i.episode import KeyMap

    path = make_robomimic(tmp_path / "d.hdf5", n=1)
    with open_dataset(path, keys=KeyMap(eef_pos="ee")) as r, pytest.raises(DataError, match="robot0_eef_pos"):
        r.load("demo_0")


def test_resolve_names(tiny_hdf5):
    with open_dataset(tiny_hdf5) as r:
        assert r.resolve_names("better") == ["demo_0", "demo_2"]
        assert r.resolve_names("demo_1, demo_3") == ["demo_1", "demo_3"]
        with pytest.raises(FormatError, match="no episode or filter key"):
            r.resolve_names("nope")


def test_reopening_the_file_every_few_demos_changes_nothing(tmp_path, monkeypatch):
    """The reader and writer reopen the HDF5 file every REOPEN_EVERY demos (HDF5 memory): with a
    reopen every 2 visits, reading, the duplicate-link check and writing give what one handle gives."""
    import s2i.formats.robomimic as rm

    src = make_robomimic(tmp_path / "in.hdf5", n=7)

    def read_and_write(out):
        with open_dataset(src) as r:
            eps = [r.load(n) for n in r.names]
            anns = {ep.name: Annotation(boundaries=np.array([0, 25, ep.length]), quality=np.array([1, 0], np.int8),
                                        score=np.array([0.8, 0.2], np.float32), actions=ep.actions * 0.5,
                                        kept=np.arange(ep.length) % 3 > 0) for ep in eps}
            get_format("robomimic").write(r, out, anns)
        with h5py.File(out) as f:
            stored = {f"{n}/{k}": f[f"data/{n}/{k}"][()] for n in f["data"] for k in ("actions", QUALITY, "s2i_kept")}
        return eps, stored

    eps_one, one = read_and_write(tmp_path / "one.hdf5")
    monkeypatch.setattr(rm, "REOPEN_EVERY", 2)
    eps_re, re = read_and_write(tmp_path / "reopened.hdf5")
    for a, b in zip(eps_one, eps_re):
        assert a.name == b.name
        np.testing.assert_array_equal(a.actions, b.actions)
        np.testing.assert_array_equal(a.eef_pos, b.eef_pos)
    assert one.keys() == re.keys() and all(np.array_equal(one[k], re[k]) for k in one)
    # A second link to demo_0 is still found when a reopen falls between the two names.
    with h5py.File(src, "a") as f:
        f["data/demo_9"] = f["data/demo_0"]
    with pytest.raises(DataError, match="same demo"):
        open_dataset(src)
