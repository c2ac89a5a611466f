"""The simulated user of the labels benchmark and the policy benchmark's labeled annotation."""

from __future__ import annotations

import json
from pathlib import Path

import h5py
import numpy as np
import pytest

from bench_data import write_truth
from s2i.episode import HIGH, LOW
from s2i.errors import ConfigError
from s2i.pipeline import RunConfig
from s2i.review.queries import run_segments
from s2i.selection import SelectionConfig
from s2i_eval import simuser
from s2i_eval.sim import ground_truth_path, load_ground_truth
from s2i_eval.simuser import SimulatedUser, label_rounds, truth_of

# A small fit (few augmentations, one epoch): the rounds test the labeling, not the selector.
CONFIG = RunConfig(selection=SelectionConfig(seed=0, train_threads=1, n_positive_per_demo=30, n_negative_per_demo=30,
                                             epochs=1, label_views=10))


@pytest.fixture
def truthful(mixed_h5: Path) -> Path:
    """``mixed_h5`` with a truth beside it: runs of perturbed steps of every length."""
    rng = np.random.default_rng(5)
    with h5py.File(mixed_h5, "r") as f:
        lengths = {n: len(g["actions"]) for n, g in f["data"].items()}
    flags = {}
    for n, t in lengths.items():
        fl = np.zeros(t, dtype=bool)
        a = int(rng.integers(0, t - 5))
        fl[a : a + int(rng.integers(1, t - a))] = True
        flags[n] = fl
    write_truth(ground_truth_path(mixed_h5), flags)
    return mixed_h5


def _plain_truth(flags: np.ndarray, start: int, end: int, rule: str) -> bool:
    share = flags[start:end].mean()
    return bool(share > 0.2) if rule == "20pct" else bool(share > 0)


def test_truth_rules_follow_their_definition(truthful: Path, tmp_path: Path) -> None:
    gt = load_ground_truth(ground_truth_path(truthful))
    with h5py.File(ground_truth_path(truthful), "r") as f:
        flags = {n: f[n]["flags"][()] for n in f}
    # unequal segments, one of a single step
    segs = [{"demo": n, "start": a, "end": b} for n, fl in flags.items()
            for a, b in zip([0, 1, 7, 20], [1, 7, 20, len(fl)])]
    for rule in simuser.TRUTH_RULES:
        got = truth_of(gt, segs, rule)
        want = [_plain_truth(flags[s["demo"]], s["start"], s["end"], rule) for s in segs]
        assert got.tolist() == want
    assert truth_of(gt, segs, "any").sum() > truth_of(gt, segs, "20pct").sum()


def test_each_round_answers_the_previous_runs_queries_from_the_truth(truthful: Path, tmp_path: Path) -> None:
    rounds = list(label_rounds(truthful, truthful, tmp_path / "w", CONFIG, SimulatedUser(), budget=6, round_size=3))
    assert [len(r.given) for r in rounds] == [0, 3, 6]
    with h5py.File(ground_truth_path(truthful), "r") as f:
        flags = {n: f[n]["flags"][()] for n in f}
    for before, after in zip(rounds, rounds[1:]):
        queries = json.loads((before.run_dir / "queries.json").read_text())["queries"]
        new = after.given[len(before.given):]
        assert new == before.answered
        assert [(q["demo"], q["start"], q["end"]) for q in queries] == [(lab.demo, lab.start, lab.end) for lab in new]
        for lab in new:
            assert lab.quality == (LOW if _plain_truth(flags[lab.demo], lab.start, lab.end, "20pct") else HIGH)
    # the last run keeps every label it was given, and says they came from the user
    last = {(s["demo"], s["start"]): s for s in run_segments(rounds[-1].run_dir)}
    summary = json.loads((rounds[-1].run_dir / "summary.json").read_text())
    sources = {(d["name"], int(s["start"])): s.get("source") for d in summary["demos"] for s in d["segments"]}
    for lab in rounds[-1].given:
        assert last[(lab.demo, lab.start)]["quality"] == lab.quality
        assert sources[(lab.demo, lab.start)] == "user"
    # the last round's answers go on with the labeling: resumed there, it gives the next run those labels
    more = list(label_rounds(truthful, truthful, tmp_path / "more", CONFIG, SimulatedUser(), budget=9, round_size=3,
                             resume=(rounds[-1].given + rounds[-1].answered, rounds[-1].rng_state)))
    assert len(more) == 1 and more[0].given == rounds[-1].given + rounds[-1].answered


def test_a_careless_user_gets_the_share_of_answers_wrong(truthful: Path, tmp_path: Path, monkeypatch) -> None:
    careful = list(label_rounds(truthful, truthful, tmp_path / "a", CONFIG, SimulatedUser(), 4, 4))[-1].given
    monkeypatch.setattr(simuser, "CARELESS_ERROR", 1.0)
    wrong = list(label_rounds(truthful, truthful, tmp_path / "b", CONFIG, SimulatedUser(careless=True), 4, 4))[-1].given
    assert [(a.demo, a.start) for a in careful] == [(b.demo, b.start) for b in wrong]  # same first queries
    assert all(a.quality != b.quality for a, b in zip(careful, wrong))


def test_random_picks_are_distinct_unlabeled_segments_reproducible_and_resumable(truthful: Path, tmp_path: Path) -> None:
    user = SimulatedUser(seed=3, careless=True)

    def labeling(tag: str, budget: int, resume=None) -> list:
        return list(label_rounds(truthful, truthful, tmp_path / tag, CONFIG, user, budget, 4, "random", resume))

    whole = labeling("a", 8)
    picks = [(lab.demo, lab.start) for lab in whole[-1].given]
    assert len(picks) == len(set(picks)) == 8
    assert labeling("b", 8)[-1].given == whole[-1].given
    # stopped after the first run and resumed: the same picks and mistakes as the whole labeling
    first = labeling("c", 0)
    resumed = labeling("d", 8, (first[0].given + first[0].answered, first[0].rng_state))
    assert [len(r.given) for r in resumed] == [4, 8]
    assert resumed[-1].given + resumed[-1].answered == whole[-1].given + whole[-1].answered


def test_bad_labelings_are_refused(truthful: Path, tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="truth rule"):
        SimulatedUser(rule="half")
    with pytest.raises(ConfigError, match="strategy"):
        next(label_rounds(truthful, truthful, tmp_path, CONFIG, SimulatedUser(), 4, 2, "loudest"))
    with pytest.raises(ConfigError, match="round size"):
        next(label_rounds(truthful, truthful, tmp_path, CONFIG, SimulatedUser(), 4, 0))


def test_the_benchmark_trains_the_labels_methods_after_10_labels(
    truthful: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from s2i_eval.bench import annotation
    from s2i_eval.bench.protocol import DataSource, get_profile, prepare_setting

    monkeypatch.setattr(annotation, "s2i_run_config", lambda seed, action_type: CONFIG)
    prof = get_profile("quick", settings=("lift-10",), methods=("original", "s2i", "s2i_labels10", "s2i_labels10_target"),
                       seeds=(1,), workers=1)
    out = tmp_path / "res"
    res = prepare_setting("lift-10", prof, out, DataSource(truthful, truthful), progress=False)
    d = out / "data" / "lift-10"
    labeled = json.loads((d / annotation.ANNOTATIONS["labels10"]).read_text())
    assert len(labeled["s2i"]["labels"]) == annotation.LABEL_BUDGET
    assert "labels" not in json.loads((d / annotation.ANNOTATIONS["s2i"]).read_text())["s2i"]
    # the labeled segments keep the user's labels in what the methods read
    anns = annotation.annotations_of(d / annotation.ANNOTATIONS["labels10"])[0]
    for lab in labeled["s2i"]["labels"]:
        a = anns[lab["demo"]]
        i = int(np.searchsorted(a.boundaries, lab["start"], side="right")) - 1
        assert a.quality[i] == (LOW if lab["quality"] == "low" else HIGH)
    # the two relabelings of one labeled annotation train on other actions
    assert res["s2i_labels10"].digest != res["s2i_labels10_target"].digest
    # reused on a second call, not made again; no temporary folder left behind
    stamp = (d / annotation.ANNOTATIONS["labels10"]).stat().st_mtime_ns
    prepare_setting("lift-10", prof, out, DataSource(truthful, truthful), progress=False)
    assert (d / annotation.ANNOTATIONS["labels10"]).stat().st_mtime_ns == stamp
    assert not [p for p in d.iterdir() if p.name.startswith(".")]
