"""``--engine ray``: the same shards as Ray tasks write the same bytes as one process."""

from __future__ import annotations

import json
import signal

import pytest
from typer.testing import CliRunner

from factories import make_robomimic, sha256
from s2i.annotate import RunConfig
from s2i.cli.main import app
from s2i.commands import optimize_dataset
from s2i.errors import DataError

ray = pytest.importorskip("ray")
pytestmark = pytest.mark.slow
FAST = ["--num-positive", "8", "--num-negative", "8", "--epochs", "1", "--backbone", "small",
        "--image-size", "32", "-q", "--no-report"]


def _init_ray(**kwargs) -> None:
    # ray.init leaves a sys.exit SIGTERM handler behind: keep the process's, for the tests after these
    sigterm = signal.getsignal(signal.SIGTERM)
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False, **kwargs)
    signal.signal(signal.SIGTERM, sigterm)


@pytest.fixture(scope="module")
def local_ray():
    _init_ray()
    yield
    ray.shutdown()


def test_ray_writes_the_same_bytes_as_one_process(tmp_path, local_ray):
    mixed = make_robomimic(tmp_path / "mixed.hdf5", n=8, length=60, seed=1)
    optimize_dataset(mixed, tmp_path / "local.hdf5", RunConfig(), workers=1)
    report = optimize_dataset(mixed, tmp_path / "ray.hdf5", RunConfig(), workers=2, engine="ray")
    assert report["demos"] == 8
    assert sha256(tmp_path / "local.hdf5") == sha256(tmp_path / "ray.hdf5")

    pytest.importorskip("torch")
    expert = make_robomimic(tmp_path / "expert.hdf5", n=3, length=60, seed=2)
    for name, extra in (("run_local", []), ("run_ray", ["--engine", "ray", "--workers", "2"])):
        r = CliRunner().invoke(app, ["run", str(mixed), "--expert", str(expert), "-o", str(tmp_path / f"{name}.hdf5"),
                                     *FAST, *extra])
        assert r.exit_code == 0, r.output
    assert sha256(tmp_path / "run_local.hdf5") == sha256(tmp_path / "run_ray.hdf5")
    s = [json.loads((tmp_path / f"{n}_s2i" / "summary.json").read_text())["demos"] for n in ("run_local", "run_ray")]
    assert s[0] == s[1]


def test_bad_data_in_a_ray_task_is_the_plain_error(tmp_path, local_ray):
    import h5py
    import numpy as np

    mixed = make_robomimic(tmp_path / "mixed.hdf5", n=8, length=60, seed=1)
    with h5py.File(mixed, "r+") as f:
        f["data/demo_6/obs/robot0_eef_pos"][7, 1] = np.nan
    with pytest.raises(DataError, match="demo_6"):
        optimize_dataset(mixed, tmp_path / "out.hdf5", RunConfig(), workers=2, engine="ray")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["mixed.hdf5"]


def _dies_once(work, model, names):
    """A shard that kills its Ray worker process the first time any shard runs (marker file)."""
    import os

    from s2i.engine_ray import ray_shard

    marker = os.environ["S2I_TEST_DIE_MARKER"]
    if os.environ.get("S2I_TEST_DIE_ALWAYS") or not os.path.exists(marker):
        open(marker, "w").close()
        os._exit(1)  # the worker dies as under the OOM killer: no exception, no cleanup
    return ray_shard(work, model, names)


@pytest.fixture
def dying_ray(tmp_path, monkeypatch):
    """``--engine ray`` whose shard function kills its worker (see ``_dies_once``); returns the
    marker path, which exists once a worker has died."""
    import sys

    from ray import cloudpickle  # Ray's own copy, the one that pickles its tasks

    import s2i.engine_ray as engine_ray

    # By value: the Ray workers cannot import this test module by name.
    cloudpickle.register_pickle_by_value(sys.modules[__name__])
    monkeypatch.setattr(engine_ray, "ray_shard", _dies_once)
    marker = tmp_path / "died"
    yield marker
    cloudpickle.unregister_pickle_by_value(sys.modules[__name__])


def _restart_ray(env: dict) -> None:
    # Ray workers take their environment from ray.init's runtime_env, fixed per cluster.
    ray.shutdown()
    _init_ray(runtime_env={"env_vars": env})


def test_a_ray_worker_that_dies_is_retried_and_the_bytes_are_the_same(tmp_path, local_ray, dying_ray):
    mixed = make_robomimic(tmp_path / "mixed.hdf5", n=8, length=60, seed=1)
    optimize_dataset(mixed, tmp_path / "local.hdf5", RunConfig(), workers=1)
    _restart_ray({"S2I_TEST_DIE_MARKER": str(dying_ray)})
    optimize_dataset(mixed, tmp_path / "ray.hdf5", RunConfig(), workers=2, engine="ray")
    assert dying_ray.exists()  # a worker did die
    assert sha256(tmp_path / "local.hdf5") == sha256(tmp_path / "ray.hdf5")


def test_a_ray_worker_that_keeps_dying_is_one_error_and_nothing_is_written(tmp_path, local_ray, dying_ray):
    from s2i.engine_ray import MAX_RETRIES
    from s2i.errors import WorkerError

    mixed = make_robomimic(tmp_path / "mixed.hdf5", n=8, length=60, seed=1)
    _restart_ray({"S2I_TEST_DIE_MARKER": str(dying_ray), "S2I_TEST_DIE_ALWAYS": "1"})
    with pytest.raises(WorkerError, match=f"died .* after {MAX_RETRIES} retries; nothing was written"):
        optimize_dataset(mixed, tmp_path / "out.hdf5", RunConfig(), workers=2, engine="ray")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["died", "mixed.hdf5"]


def test_the_ray_engine_keeps_the_callers_sigterm_handler(tmp_path):
    # s2i starts Ray itself when it is not running; Ray's driver would replace the process's
    # SIGTERM handler with sys.exit (and keep it after shutdown), so a SIGTERM would no longer
    # reach s2i's own cleanup, nor end a process forked later the default way.
    mixed = make_robomimic(tmp_path / "mixed.hdf5", n=4, length=40, seed=1)
    ray.shutdown()
    mine = lambda signum, frame: None  # noqa: E731
    before = signal.signal(signal.SIGTERM, mine)
    try:
        optimize_dataset(mixed, tmp_path / "ray.hdf5", RunConfig(), workers=2, engine="ray")
        assert ray.is_initialized() and signal.getsignal(signal.SIGTERM) is mine
    finally:
        ray.shutdown()
        signal.signal(signal.SIGTERM, before)
