"""Profiles, resumable cells and the tables, with a stub in place of training (fast)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from s2i_eval.bench import cost, protocol, tables
from s2i_eval.bench.annotation import _read_annotated, s2i_run_config
from s2i_eval.bench.methods import apply_method
from s2i_eval.bench.protocol import Cell, CellJob, DataSource, get_profile, run_profile

from s2i.errors import ConfigError


def test_profiles_are_valid_and_the_full_one_is_the_papers() -> None:
    full = protocol.PROFILES["full"]
    assert full.seeds == (1, 42, 233, 3407, 9989) and full.episodes == 50 and full.last_n == 10
    assert len(full.settings) == 6 and set(full.methods) == set(protocol.ALL_METHODS)
    assert full.iterations == 200_000 and len(full.checkpoints) == 20
    quick = protocol.PROFILES["quick"]
    assert set(quick.settings) == {"lift-10", "can-30"} and len(quick.seeds) >= 2
    assert {"original", "s2i"} <= set(quick.methods)
    est = cost.estimate_seconds(quick)
    assert est["wall_s"] < 90 * 60 < cost.estimate_seconds(full)["wall_s"]


def test_profile_validation() -> None:
    with pytest.raises(ConfigError, match="original"):
        get_profile("quick", methods=("s2i",))
    with pytest.raises(ConfigError, match="setting"):
        get_profile("quick", settings=("lift-11",))
    with pytest.raises(ConfigError, match="multiple"):
        get_profile("quick", iterations=1500, checkpoint_every=1000)
    with pytest.raises(ConfigError, match="last_n"):
        get_profile("quick", last_n=9)
    with pytest.raises(ConfigError, match="unknown profile"):
        get_profile("slow")


def test_cells_are_seed_major_and_fingerprint_ignores_the_grid() -> None:
    p = get_profile("quick")
    cells = p.cells()
    assert len(cells) == len(p.seeds) * len(p.settings) * len(p.methods)
    assert [c.seed for c in cells[: len(p.settings) * len(p.methods)]] == [p.seeds[0]] * (len(p.settings) * len(p.methods))
    assert get_profile("quick", seeds=(5,), workers=1).fingerprint() == p.fingerprint()
    assert get_profile("quick", episodes=7).fingerprint() != p.fingerprint()
    # the operator model is not a field any more (only family A's data): a v2 profile's fingerprint never named it
    assert p.fingerprint() == "58beb4ecdecd"
    with pytest.raises(TypeError, match="operators"):
        get_profile("quick", operators="v1")


def _fake_runner(calls: list[Cell]):
    def run(job: CellJob) -> dict:
        calls.append(job.cell)
        rng = np.random.default_rng([job.cell.seed, len(job.cell.method)])
        base = 0.5 if job.cell.method == "original" else 0.6
        srs = np.clip(base + rng.normal(0, 0.05, 3), 0, 1)
        rec = {
            "setting": job.cell.setting, "method": job.cell.method, "seed": job.cell.seed, "policy": "bc_rnn",
            "fingerprint": job.profile.fingerprint(), "utilization": job.utilization, "data_digest": job.digest,
            "checkpoints": [{"iteration": 1000 * (i + 1), "success_rate": float(s), "successes": int(20 * s),
                             "episodes": 20, "mean_steps": 50.0, "success": []} for i, s in enumerate(srs)],
        }
        Path(job.result_path).write_text(json.dumps(rec))
        return rec

    return run


def test_run_profile_resumes_without_recomputing_finished_cells(mixed_h5: Path, tmp_path: Path) -> None:
    prof = get_profile("quick", settings=("lift-10",), methods=("original", "l2d_oracle", "awe"), seeds=(1, 2), workers=1)
    src = {"lift-10": DataSource(mixed_h5, mixed_h5)}
    out = tmp_path / "res"
    calls: list[Cell] = []
    recs = run_profile(prof, out, src, progress=False, runner=_fake_runner(calls))
    assert len(recs) == len(calls) == 6
    assert (out / "data" / "lift-10" / "awe.hdf5").exists()
    assert json.loads((out / "data" / "lift-10" / "l2d_oracle.json").read_text())["utilization"] < 1
    # interrupted run: one cell lost -> only that one is recomputed
    Cell("lift-10", "awe", 2).path(out).unlink()
    calls.clear()
    recs = run_profile(prof, out, src, progress=False, runner=_fake_runner(calls))
    assert calls == [Cell("lift-10", "awe", 2)] and len(recs) == 6
    # another configuration in the same folder is refused
    with pytest.raises(ConfigError, match="another configuration"):
        run_profile(get_profile("quick", settings=("lift-10",), episodes=3, workers=1), out, src, runner=_fake_runner([]))


def test_a_cell_trained_on_other_data_is_refused(mixed_h5: Path, tmp_path: Path) -> None:
    """The cell keeps the digest of its training set; when the method's data change (a new default,
    other generated data) the old cell is not mixed with new ones."""
    import h5py

    from s2i_eval.bench.policies import training_digest

    prof = get_profile("quick", settings=("lift-10",), methods=("original", "l2d_oracle"), seeds=(1,), workers=1)
    src = {"lift-10": DataSource(mixed_h5, mixed_h5)}
    out = tmp_path / "res"
    run_profile(prof, out, src, progress=False, runner=_fake_runner([]))
    orig = out / "data" / "lift-10" / "original.hdf5"
    rec = json.loads(Cell("lift-10", "original", 1).path(out).read_text())
    assert rec["data_digest"] == training_digest(orig) and len(rec["data_digest"]) == 12
    # same data: resumed without a run
    calls: list[Cell] = []
    run_profile(prof, out, src, progress=False, runner=_fake_runner(calls))
    assert calls == []
    # one action of the original training set changes -> its digest, and the cell is refused
    with h5py.File(orig, "a") as f:
        f["data/demo_0/actions"][0, 0] += 0.01
    (out / "data" / "lift-10" / "original.json").write_text(
        json.dumps({**json.loads((out / "data" / "lift-10" / "original.json").read_text()), "digest": training_digest(orig)}))
    with pytest.raises(ConfigError, match="other data"):
        run_profile(prof, out, src, progress=False, runner=_fake_runner([]))


def test_tables_gain_best_last_and_outputs(tmp_path: Path) -> None:
    def rec(method: str, setting: str, seed: int, srs: list[float], util: float = 1.0) -> dict:
        return {"method": method, "setting": setting, "seed": seed, "utilization": util,
                "checkpoints": [{"iteration": 100 * (i + 1), "success_rate": s, "successes": 0, "episodes": 10,
                                 "mean_steps": 1.0} for i, s in enumerate(srs)]}

    records = [
        rec("original", "lift-10", 1, [0.2, 0.4, 0.4]), rec("original", "lift-10", 2, [0.4, 0.6, 0.2]),
        rec("s2i", "lift-10", 1, [0.6, 0.6, 0.4]), rec("s2i", "lift-10", 2, [0.2, 0.8, 0.6]),
        rec("original", "can-30", 1, [0.5, 0.5, 0.5]), rec("s2i", "can-30", 1, [0.2, 0.4, 0.4]),
        rec("l2d_oracle", "lift-10", 1, [0.1, 0.1, 0.1], 0.5),
    ]
    s = tables.summarize(records, last_n=2)
    assert s["settings"] == ["lift-10", "can-30"] and s["methods"] == ["original", "l2d_oracle", "s2i"]
    row = {r["method"]: r for r in s["rows"]}
    o, x = row["original"]["settings"]["lift-10"], row["s2i"]["settings"]["lift-10"]
    assert o["best"] == pytest.approx(0.5) and o["last"] == pytest.approx(0.4)
    assert x["best"] == pytest.approx(0.7) and x["last"] == pytest.approx(0.6)
    assert x["gain_best"] == pytest.approx(0.4)
    assert row["s2i"]["settings"]["can-30"]["gain_best"] == pytest.approx(-0.2)
    assert row["s2i"]["avg_gain_best"] == pytest.approx(0.1) and row["s2i"]["improved_best"] == 1
    # l2d only has seed 1: its gain is against Original's seed 1 (best 0.4)
    assert row["l2d_oracle"]["settings"]["lift-10"]["gain_best"] == pytest.approx(-0.75)
    assert row["l2d_oracle"]["utilization"] == 0.5
    summary = tables.write_all(records, tmp_path, last_n=2, title="t")
    md = (tmp_path / "table.md").read_text()
    assert "| Method | Lift-10 | Can-30 |" in md and "**0.700** / **0.600**" in md and "+10.00%" in md
    assert (tmp_path / "success.png").stat().st_size > 1000
    assert (tmp_path / "results.csv").read_text().count("\n") == 1 + 3 * len(records)
    assert json.loads((tmp_path / "summary.json").read_text())["rows"][0]["method"] == summary["rows"][0]["method"]


def test_gain_against_zero_success_is_nan_not_counted() -> None:
    recs = [{"method": m, "setting": "lift-10", "seed": 1, "utilization": 1.0,
             "checkpoints": [{"iteration": 1, "success_rate": v, "successes": 0, "episodes": 1, "mean_steps": 1}]}
            for m, v in (("original", 0.0), ("s2i", 0.5))]
    row = tables.summarize(recs, 1)["rows"][1]
    assert np.isnan(row["avg_gain_best"]) and row["improved_best"] == 0


def test_parse_source() -> None:
    name, src = protocol.parse_source("can-30=/a/b.hdf5:/c/d.hdf5")
    assert name == "can-30" and src.mixed == Path("/a/b.hdf5") and src.expert == Path("/c/d.hdf5")
    with pytest.raises(ConfigError):
        protocol.parse_source("can-30=/a/b.hdf5")
    with pytest.raises(ConfigError):
        protocol.parse_source("cup-3=/a:/b")


def test_s2i_family_reads_the_pipeline_output_and_never_overwrites_it(
    mixed_h5: Path, annotated_h5: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import shutil

    import s2i.pipeline

    def fake_run(mixed, out, **kwargs):  # the selector needs torch training: use a prepared annotation
        shutil.copyfile(annotated_h5, out)
        return {}

    monkeypatch.setattr(s2i.pipeline, "run", fake_run)
    prof = get_profile("quick", settings=("lift-10",), methods=("original", "s2i", "s2i_norelabel", "seg_discard"),
                       seeds=(1,), workers=1)
    out = tmp_path / "res"
    run_profile(prof, out, {"lift-10": DataSource(mixed_h5, mixed_h5)}, progress=False, runner=_fake_runner([]))
    d = out / "data" / "lift-10"
    # the run's output is pinned (boundaries, labels, exact scores, its record) and not kept
    assert sorted(p.name for p in d.iterdir() if "annotat" in p.name) == ["s2i_annotation.json"]
    pinned, meta = _read_annotated(d / "s2i_annotation.json")
    made, made_meta = _read_annotated(annotated_h5)
    assert meta == made_meta and pinned.keys() == made.keys()
    for n, a in made.items():
        np.testing.assert_array_equal(pinned[n].boundaries, a.boundaries)
        np.testing.assert_array_equal(pinned[n].quality, a.quality)
        assert pinned[n].score.dtype == np.float32 and pinned[n].score.tobytes() == a.score.tobytes()
    assert apply_method("s2i", mixed_h5, tmp_path / "a.hdf5", d / "s2i_annotation.json").digest == \
        apply_method("s2i", mixed_h5, tmp_path / "b.hdf5", annotated_h5).digest
    utils = {m: json.loads((d / f"{m}.json").read_text())["utilization"] for m in prof.methods}
    assert utils["s2i"] == 1.0 and utils["seg_discard"] < utils["s2i_norelabel"] < 1.0


def test_a_reused_s2i_annotation_made_with_other_settings_is_refused(
    mixed_h5: Path, annotated_h5: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The S2I annotation in a data folder is reused (it is a grid's pinned input) only while it was
    made with the settings this version would use: a changed default must not keep the old labels."""
    import shutil

    import h5py

    import s2i.pipeline
    from s2i.errors import DataError

    def no_run(*args, **kwargs):
        raise AssertionError("the pipeline ran although a usable annotation was there")

    monkeypatch.setattr(s2i.pipeline, "run", no_run)
    prof = get_profile("quick", settings=("lift-10",), methods=("original", "s2i"), seeds=(1,), workers=1)
    out = tmp_path / "res"
    d = out / "data" / "lift-10"
    d.mkdir(parents=True)
    annotated = d / "s2i_annotated.hdf5"

    def annotate_with(seed: int, lacking: str = "", labels: list | None = None, **selection) -> None:
        (d / "s2i_annotation.json").unlink(missing_ok=True)  # pinned from the output kept there
        shutil.copyfile(annotated_h5, annotated)
        cfg = s2i_run_config(seed, prof.action_space).to_dict()
        cfg["selection"].pop(lacking, None)  # recorded before that option existed
        cfg["selection"].update(selection)
        record = {"config": cfg, "action_type": "relative", **({"labels": labels} if labels else {})}
        with h5py.File(annotated, "a") as f:
            f["data"].attrs["s2i"] = json.dumps(record)

    src = {"lift-10": DataSource(mixed_h5, mixed_h5)}
    annotate_with(prof.data_seed, lacking="pace")
    run_profile(prof, out, src, progress=False, runner=_fake_runner([]))
    annotate_with(prof.data_seed + 1)
    for f in d.glob("s2i.*"):
        f.unlink()
    with pytest.raises(DataError, match=f"selection.seed {prof.data_seed + 1} -> {prof.data_seed}"):
        run_profile(prof, out, src, progress=False, runner=_fake_runner([]))
    # made before the roughness check existed, i.e. with lambda 0, while today's default is 1
    annotate_with(prof.data_seed, lacking="smoothness_weight")
    with pytest.raises(DataError, match=r"selection.smoothness_weight 0.0 \(not recorded\) -> 1.0"):
        run_profile(prof, out, src, progress=False, runner=_fake_runner([]))
    # the weight of labels changes nothing of a run without labels, and refuses one with them
    annotate_with(prof.data_seed, label_views=7)
    run_profile(prof, out, src, progress=False, runner=_fake_runner([]))
    annotate_with(prof.data_seed, label_views=7, labels=[{"demo": "demo_0", "start": 0, "end": 5, "quality": "low"}])
    for f in d.glob("s2i.*"):
        f.unlink()
    with pytest.raises(DataError, match=r"selection.label_views 7 -> 300"):
        run_profile(prof, out, src, progress=False, runner=_fake_runner([]))


def test_an_option_added_after_the_annotation_counts_as_its_value_before_it_existed() -> None:
    """A record made before an option existed lacks its key; it was made with the value that
    reproduces s2i before the option (``before``), which need not be today's default."""
    from s2i_eval.bench.annotation import _changes

    before = {"selection": {"seed": 0, "pace": "expert", "smooth": 0.0, "k": 64}, "top": 1}
    old = {"selection": {"seed": 0, "k": 64}, "top": 1}
    assert _changes(old, {"selection": {"seed": 0, "pace": "expert", "smooth": 0.0, "k": 64}, "top": 1}, before) == []
    assert _changes(old, {"selection": {"seed": 0, "pace": "own", "smooth": 1.0, "k": 64}, "top": 1}, before) == [
        "selection.pace 'expert' (not recorded) -> 'own'", "selection.smooth 0.0 (not recorded) -> 1.0"]
    assert _changes(old, {"selection": {"seed": 1, "pace": "expert", "smooth": 0.0, "k": 64}, "top": 2}, before) == [
        "selection.seed 0 -> 1", "top 1 -> 2"]
    # a recorded key the new config lacks, and a key without a known value before, are changes
    assert _changes({"a": 1, "b": 2}, {"a": 1}, {"a": 1}) == ["b 2 -> None"]
    assert _changes({"a": 1}, {"a": 1, "c": 3}, {"a": 1}) == ["c None -> 3"]
    # an option s2i has removed since: no change where the record had it switched off
    removed = {"selection": {"bow": 0.0}}
    assert _changes({"selection": {"k": 64, "bow": 0.0}}, {"selection": {"k": 64}}, {}, removed) == []
    assert _changes({"selection": {"k": 64, "bow": 0.2}}, {"selection": {"k": 64}}, {}, removed) == [
        "selection.bow 0.2 -> (removed from s2i)"]


def test_records_of_removed_options_read_as_todays_config_where_they_were_off() -> None:
    from s2i.optimization import OptimizationConfig
    from s2i.selection import SelectionConfig
    from s2i.errors import ConfigError

    assert SelectionConfig.from_dict({**SelectionConfig().to_dict(), "style_bow": 0.0, "positive_crop": 1.0}) == SelectionConfig()
    with pytest.raises(ConfigError, match=r"\['style_bow'\] were set"):
        SelectionConfig.from_dict({**SelectionConfig().to_dict(), "style_bow": 0.2})
    with pytest.raises(ConfigError, match="unknown selection options"):
        SelectionConfig.from_dict({**SelectionConfig().to_dict(), "nonsense": 1})
    assert set(OptimizationConfig.REMOVED) == {"relabel"} and "relabel" not in OptimizationConfig.__dataclass_fields__


def test_diffusion_profiles_train_on_absolute_actions() -> None:
    from s2i_eval.bench.diffusion import DiffusionTrainer

    quick, full = protocol.PROFILES["quick-dp"], protocol.PROFILES["full-dp"]
    assert quick.action_space == full.action_space == "absolute"
    assert protocol.PROFILES["quick"].action_space == "relative"
    trainer = quick.trainer()
    assert isinstance(trainer, DiffusionTrainer)
    assert trainer.config.down_dims == (32, 64, 128) and trainer.config.iterations == quick.iterations
    assert full.trainer().config.down_dims == (256, 512, 1024)  # DP's own network in the paper's profile
    assert full.seeds == protocol.PAPER_SEEDS and len(full.settings) == 6
    assert quick.fingerprint() != protocol.PROFILES["quick"].fingerprint()
    with pytest.raises(ConfigError, match="policy_options"):
        get_profile("quick", policy_options={"down_dims": (8,)})  # a DP option on BC-RNN
    with pytest.raises(ConfigError, match="unknown policy"):
        get_profile("quick", policy="act")


@pytest.mark.slow
def test_absolute_profile_prepares_every_method_on_the_absolute_copy(mixed_h5: Path, tmp_path: Path) -> None:
    pytest.importorskip("robosuite")  # the absolute copy reads the controller frame from a robosuite env
    import h5py

    prof = get_profile("quick-dp", settings=("lift-10",), methods=("original", "awe"), seeds=(1,), workers=1)
    out = tmp_path / "res"
    run_profile(prof, out, {"lift-10": DataSource(mixed_h5, mixed_h5)}, progress=False, runner=_fake_runner([]))
    d = out / "data" / "lift-10" / "abs"
    with h5py.File(d / "mixed.hdf5", "r") as f, h5py.File(mixed_h5, "r") as src, h5py.File(d / "original.hdf5", "r") as o:
        assert f["data"].attrs["s2i_action_space"] == "absolute"
        name = sorted(src["data"])[0]
        rel, pos = src["data"][name]["actions"][()], src["data"][name]["obs/robot0_eef_pos"][()]
        np.testing.assert_allclose(f["data"][name]["actions"][:, :3], pos + 0.05 * rel[:, :3])
        assert len(o["data"]) == len(src["data"])
    assert (d / "awe.hdf5").exists() and not (out / "data" / "lift-10" / "awe.hdf5").exists()


@pytest.mark.skipif(not Path("/proc/self").exists(), reason="PR_SET_PDEATHSIG is Linux-only")
def test_cell_workers_end_with_a_killed_benchmark(tmp_path: Path) -> None:
    import os
    import signal
    import subprocess
    import sys
    import time

    script = tmp_path / "parent.py"
    script.write_text(
        "import multiprocessing, os, sys, time\n"
        "from concurrent.futures import ProcessPoolExecutor\n"
        "from s2i_eval.bench.protocol import _worker_init\n"
        "if __name__ == '__main__':\n"
        "    ctx = multiprocessing.get_context('spawn')\n"
        "    with ProcessPoolExecutor(1, mp_context=ctx, initializer=_worker_init) as pool:\n"
        "        print(pool.submit(os.getpid).result(), flush=True)\n"
        "        pool.submit(time.sleep, 60)\n"
        "        time.sleep(60)\n"
    )
    parent = subprocess.Popen([sys.executable, str(script)], stdout=subprocess.PIPE, text=True)
    child = int(parent.stdout.readline())
    parent.send_signal(signal.SIGKILL)
    parent.wait()
    deadline = time.time() + 10
    while time.time() < deadline:
        try:
            os.kill(child, 0)
        except ProcessLookupError:
            return
        time.sleep(0.2)
    os.kill(child, signal.SIGKILL)
    pytest.fail("the worker outlived its killed parent")


@pytest.mark.parametrize(("attrs", "ok"), [
    ({"operator_model": "v2", "expert_source": "operators"}, True),
    ({"operator_model": "v2"}, False),  # written before v2's experts were its better operators
    ({}, False),  # v1 files carry neither attribute
    ({"operator_model": "v2", "expert_source": "scripted"}, False),
])
def test_a_reused_data_folder_must_match_the_generator(tmp_path: Path, attrs: dict, ok: bool) -> None:
    import h5py

    from s2i_eval.sim.generate import check_reference_set

    expert = tmp_path / "mixed_expert.hdf5"
    with h5py.File(expert, "w") as f:
        f.create_group("data").attrs["s2i_generator"] = json.dumps({"task": "lift", **attrs})
    if ok:
        check_reference_set(expert, "lift-10")
    else:
        with pytest.raises(ConfigError, match="remove"):
            check_reference_set(expert, "lift-10")


def test_a_stopped_cell_resumes_with_the_checkpoints_its_trainer_saved(tmp_path: Path) -> None:
    """Evaluations after the trainer's last saved state are dropped (they are redone)."""
    import torch

    from s2i_eval.bench.policies import TRAIN_STATE

    prof = get_profile("quick", settings=("lift-10",), methods=("original",), seeds=(1,), workers=1)
    job = CellJob(Cell("lift-10", "original", 1), "x.hdf5", str(tmp_path / "seed_1.json"), prof, 1.0, digest="abc")
    partial = tmp_path / "seed_1.partial"
    assert protocol._partial_cell(partial, job) == ([], 0.0, 0.0)
    partial.mkdir()
    cps = [{"iteration": 1000, "success_rate": 0.5}, {"iteration": 2000, "success_rate": 0.6}]
    (partial / "checkpoints.json").write_text(json.dumps({"digest": "abc", "checkpoints": cps, "train_s": 10, "eval_s": 5}))
    assert protocol._partial_cell(partial, job) == ([], 0.0, 0.0)  # no training state: start afresh
    torch.save({"iteration": 1000}, partial / TRAIN_STATE)
    assert protocol._partial_cell(partial, job) == (cps[:1], 10.0, 5.0)
    with pytest.raises(ConfigError, match="other training data"):
        protocol._partial_cell(partial, CellJob(job.cell, "x.hdf5", job.result_path, prof, 1.0, digest="def"))


def test_a_cell_trains_on_one_torch_thread_wherever_it_runs(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """In-process (``--workers 1``) as in a pool worker; the caller's thread count comes back."""
    import torch

    from s2i_eval.bench import rollout

    seen: list[int] = []

    class _Trainer:
        resumable = False

        def train(self, dataset: Path, seed: int):
            seen.append(torch.get_num_threads())
            yield 1000, None

    monkeypatch.setattr(protocol.Profile, "trainer", lambda self: _Trainer())
    monkeypatch.setattr(rollout, "read_env_args", lambda path: {})
    monkeypatch.setattr(rollout, "make_env", lambda args, space: type("E", (), {"close": lambda self: None})())
    monkeypatch.setattr(rollout, "evaluate", lambda *a, **k: [type("R", (), {"success": True, "steps": 5})()])
    prof = get_profile("quick", settings=("lift-10",), methods=("original",), seeds=(1,), workers=1)
    job = CellJob(Cell("lift-10", "original", 1), "x.hdf5", str(tmp_path / "seed_1.json"), prof, 1.0)
    before = torch.get_num_threads()
    try:
        torch.set_num_threads(2)
        rec = protocol.run_cell(job)
        assert torch.get_num_threads() == 2
    finally:
        torch.set_num_threads(before)
    assert seen == [1] and rec["checkpoints"][0]["success_rate"] == 1.0


def test_sigterm_stops_a_pool_run_without_waiting_for_its_cells(tmp_path: Path) -> None:
    """``s2i bench run`` under SIGTERM: the pool's workers are ended, not waited for."""
    import os
    import signal
    import subprocess
    import sys
    import time

    script = tmp_path / "parent.py"
    script.write_text(
        "import os, sys, time\n"
        "from s2i_eval.bench.protocol import run_jobs\n"
        "from s2i.io.signals import sigterm_raises\n"
        "if __name__ == '__main__':\n"
        "    print('ready', flush=True)\n"
        "    with sigterm_raises():\n"
        "        run_jobs([120, 120], 2, lambda job, rec: None, runner=time.sleep)\n"
    )
    parent = subprocess.Popen([sys.executable, str(script)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    assert parent.stdout.readline().strip() == "ready"
    time.sleep(8)  # let the two spawned workers start their cells
    kids = subprocess.run(["pgrep", "-P", str(parent.pid), "-f", "spawn_main"], capture_output=True, text=True).stdout
    children = [int(p) for p in kids.split()]  # the two workers (not multiprocessing's resource tracker)
    assert len(children) == 2
    t0 = time.time()
    parent.send_signal(signal.SIGTERM)
    try:
        parent.wait(timeout=30)
    finally:
        if parent.poll() is None:
            parent.kill()
    assert time.time() - t0 < 30 and parent.returncode != 0
    time.sleep(1)
    alive = []
    for c in children:
        try:
            os.kill(c, 0)
            alive.append(c)
        except ProcessLookupError:
            pass
    assert alive == []


def test_decisive_schedule_evaluates_the_second_half_at_robomimics_horizon() -> None:
    p = get_profile("decisive")
    assert p.seeds == protocol.PAPER_SEEDS and p.last_n == 8
    assert p.checkpoints == list(range(1000, 16_001, 1000))
    assert p.evaluated == list(range(9000, 16_001, 1000))  # 8 evenly spaced over the second half
    assert p.episodes_at(8000) == 0 and p.episodes_at(9000) == 50
    assert all(protocol.SETTINGS[s].horizon == 400 for s in protocol.SETTINGS)
    # which start states are rolled out where changes the records, so it changes the fingerprint
    assert get_profile("decisive", early_episodes=10).fingerprint() != p.fingerprint()
    assert get_profile("decisive", last_n=4).fingerprint() != p.fingerprint()
    assert get_profile("decisive", early_episodes=10).episodes_at(8000) == 10
    with pytest.raises(ConfigError, match="early_episodes"):
        get_profile("decisive", early_episodes=51)
    # the quick profile evaluates every checkpoint, as before
    assert get_profile("quick").evaluated == get_profile("quick").checkpoints
    # the cost of a cell counts the rolled-out checkpoints only
    one = dict(settings=("lift-10",), methods=("original",), seeds=(1,), workers=1)
    a, b = cost.estimate_seconds(get_profile("decisive", **one)), cost.estimate_seconds(get_profile("decisive", early_episodes=50, **one))
    assert a["train_core_s"] == b["train_core_s"] and b["eval_core_s"] == pytest.approx(2 * a["eval_core_s"])


def test_horizons_are_part_of_the_fingerprint(monkeypatch: pytest.MonkeyPatch) -> None:
    from s2i_eval.bench import rollout

    p = get_profile("decisive")
    before = p.fingerprint()
    monkeypatch.setitem(rollout.HORIZONS, "Lift", 200)
    assert protocol.SETTINGS["lift-10"].horizon == 200 and p.fingerprint() != before


def test_a_cell_rolls_out_only_its_evaluated_checkpoints_and_records_steps_and_machine(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from s2i_eval.bench import rollout

    calls: list[tuple[int, int]] = []

    class _Trainer:
        resumable = False

        def train(self, dataset: Path, seed: int):
            for it in (1000, 2000, 3000, 4000):
                yield it, it

    def evaluate(env, policy, seed, episodes, horizon):
        calls.append((policy, episodes, horizon))
        return [type("R", (), {"success": e % 2 == 0, "steps": 17 + e if e % 2 == 0 else horizon})() for e in range(episodes)]

    monkeypatch.setattr(protocol.Profile, "trainer", lambda self: _Trainer())
    monkeypatch.setattr(rollout, "read_env_args", lambda path: {})
    monkeypatch.setattr(rollout, "make_env", lambda args, space: type("E", (), {"close": lambda self: None})())
    monkeypatch.setattr(rollout, "evaluate", evaluate)
    prof = get_profile("quick", settings=("lift-10",), methods=("original",), seeds=(1,), workers=1,
                       iterations=4000, last_n=2, episodes=3, early_episodes=0)
    rec = protocol.run_cell(CellJob(Cell("lift-10", "original", 1), "x.hdf5", str(tmp_path / "seed_1.json"), prof, 1.0))
    assert calls == [(3000, 3, 400), (4000, 3, 400)]
    assert [c["iteration"] for c in rec["checkpoints"]] == [3000, 4000]
    assert rec["checkpoints"][0]["steps"] == [17, 400, 19] and rec["checkpoints"][0]["success"] == [True, False, True]
    assert rec["horizon"] == 400 and rec["fingerprint"] == prof.fingerprint()
    assert rec["machine"]["torch"] and "cpu_family" in rec["machine"]
    assert json.loads((tmp_path / "seed_1.json").read_text()) == rec


def test_training_digest_is_taken_over_float32(tmp_path: Path) -> None:
    """The policy trains on float32: float64 actions differing in their last bit (relabeling on
    another CPU family) are the same training data; a change a float32 sees is not."""
    import h5py

    from s2i_eval.bench.policies import training_digest

    rng = np.random.default_rng(0)
    actions = rng.uniform(-1, 1, (20, 7))

    def write(path: Path, a: np.ndarray) -> Path:
        with h5py.File(path, "w") as f:
            g = f.create_group("data/demo_0")
            g["actions"] = a
            g["obs/robot0_eef_pos"] = np.arange(60, dtype=np.float64).reshape(20, 3)
        return path

    ref = training_digest(write(tmp_path / "a.hdf5", actions))
    last_bit = np.nextafter(actions, 2.0)  # one ulp up: float32 rounds both to the same value
    assert not np.array_equal(last_bit, actions)
    assert np.array_equal(last_bit.astype(np.float32), actions.astype(np.float32))
    assert training_digest(write(tmp_path / "b.hdf5", last_bit)) == ref
    moved = actions.copy()
    moved[3, 2] += 1e-4
    assert training_digest(write(tmp_path / "c.hdf5", moved)) != ref
