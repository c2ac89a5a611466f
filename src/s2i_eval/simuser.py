"""A simulated person who answers S2I's queries from the simulator's truth, round by round.

The truth is the ground-truth file that ``s2i sim generate`` writes beside a mixed set
(``SET.gt.hdf5``). A segment is low when more than 20 % of its steps are perturbed (rule
``"20pct"``, the selection benchmark's) or when any of them is (rule ``"any"``). A careless user
answers :data:`CARELESS_ERROR` of the queries wrong.

:func:`label_rounds` runs the workflow a person follows (``s2i run --queries N``, answer,
``s2i run --labels ... --queries N`` again) and yields each round's run; the labels benchmark
(``benchmarks/bench_labels.py``) scores every round, the policy benchmark trains on the last one
(:func:`labeled_annotation`).
"""

from __future__ import annotations

import os
import tempfile
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from s2i.episode import HIGH, LOW
from s2i.errors import ConfigError
from s2i.review.queries import demo_segments, next_queries, run_segments
from s2i.selection.labels import Label, labels_json
from s2i_eval.sim.hdf5 import LOW_FRACTION, GroundTruth, load_ground_truth, segment_ground_truth

#: Share of the queries a careless user answers wrong.
CARELESS_ERROR = 0.1

#: Share of a segment's steps that must be perturbed for each truth rule to call it low.
TRUTH_RULES = {"20pct": LOW_FRACTION, "any": 0.0}

STRATEGIES = ("query", "random")


@dataclass(frozen=True)
class SimulatedUser:
    """Who answers: the truth ``rule``, careless or not, and the ``seed`` of mistakes and random picks."""

    rule: str = "20pct"
    careless: bool = False
    seed: int = 0

    def __post_init__(self) -> None:
        if self.rule not in TRUTH_RULES:
            raise ConfigError(f"unknown truth rule {self.rule!r}; choose from {', '.join(TRUTH_RULES)}")


@dataclass(frozen=True)
class Round:
    """One run of a labeling: the labels it was given, its output and run folder, and the
    answers to its queries (the next run's new labels), with the random state after them."""

    given: tuple[Label, ...]
    answered: tuple[Label, ...]
    output: Path
    run_dir: Path
    seconds: float
    segments: list[dict]  # run_segments(run_dir)
    true_low: np.ndarray  # (N,) bool, each segment's truth under the user's rule
    rng_state: dict  # the labeling's random state after the answers (to resume it)


def truth_of(gt: GroundTruth, segments: list[dict], rule: str) -> np.ndarray:
    """(N,) bool, True where a run's segment (``run_segments`` order: demo by demo) is low by ``rule``."""
    out = np.zeros(len(segments), dtype=bool)
    for demo, (idx, b) in demo_segments(segments).items():
        out[idx] = segment_ground_truth(gt, demo, b, TRUTH_RULES[rule])
    return out


def label_rounds(
    mixed: Path, expert: Path, work: Path, config, user: SimulatedUser, budget: int, round_size: int,
    strategy: str = "query", resume: tuple[Sequence[Label], dict] | None = None,
) -> Iterator[Round]:
    """Run S2I on ``mixed``, answer ``round_size`` segments, rerun with the labels so far, ... until
    ``budget`` labels are given; yield each run once its segments are answered (``budget //
    round_size + 1`` runs; the last one's answers extend the labeling past the budget).

    ``strategy`` ``"query"`` answers the run's own queries (:func:`s2i.review.queries.next_queries`);
    ``"random"`` answers segments drawn at random among the unlabeled ones (the baseline).
    ``config`` is the ``RunConfig`` of every run; runs write into ``work/round<k>/``.
    ``resume``: the labels and random state of a labeling's last yielded round (its ``given``
    plus ``answered``, and ``rng_state``): the labeling goes on from there.
    """
    from s2i.pipeline import run

    if strategy not in STRATEGIES:
        raise ConfigError(f"unknown strategy {strategy!r}; choose from {', '.join(STRATEGIES)}")
    if round_size < 1 or budget < 0:
        raise ConfigError(f"the round size must be >= 1 and the budget >= 0, got {round_size} and {budget}")
    gt = load_ground_truth(Path(mixed).with_name(Path(mixed).stem + ".gt.hdf5"))
    rng = np.random.default_rng([user.seed, 7])  # random picks, then mistakes, in the order they happen
    labels: list[Label] = []
    if resume is not None:
        labels, rng.bit_generator.state = list(resume[0]), resume[1]
    for r in range(len(labels) // round_size, budget // round_size + 1):
        d = Path(work) / f"round{r}"
        d.mkdir(parents=True)
        given = d / "given.json"
        given.write_text(labels_json(labels))
        t0 = time.perf_counter()
        out = d / "out.hdf5"
        run(mixed, out, expert=expert, config=config, labels=given if labels else None,
            queries=round_size if strategy == "query" else 0, report=False, progress=False)
        seconds = time.perf_counter() - t0
        run_dir = d / "out_s2i"
        segs = run_segments(run_dir)
        true_low = truth_of(gt, segs, user.rule)
        truth = {(s["demo"], s["start"]): bool(t) for s, t in zip(segs, true_low)}
        if strategy == "query":
            picks = next_queries(run_dir, round_size)
        else:
            done = {(lab.demo, lab.start) for lab in labels}
            free = [s for s in segs if (s["demo"], s["start"]) not in done]
            picks = [free[i] for i in rng.choice(len(free), size=min(round_size, len(free)), replace=False)]
        new = []
        for q in picks:
            wrong = user.careless and rng.random() < CARELESS_ERROR
            low = truth[(q["demo"], q["start"])] != wrong
            new.append(Label(q["demo"], q["start"], q["end"], LOW if low else HIGH))
        yield Round(tuple(labels), tuple(new), out, run_dir, seconds, segs, true_low, rng.bit_generator.state)
        labels += new


def labeled_annotation(
    mixed: Path, expert: Path, out: Path, config, budget: int, round_size: int, user: SimulatedUser = SimulatedUser(),
) -> Path:
    """Write to ``out`` (atomically) S2I's output on ``mixed`` after ``budget`` labels
    in rounds of ``round_size``, answered by ``user`` to S2I's queries."""
    out = Path(out)
    with tempfile.TemporaryDirectory(dir=out.parent, prefix=f".{out.name}.") as tmp:
        *_, last = label_rounds(mixed, expert, Path(tmp), config, user, budget, round_size)
        os.replace(last.output, out)
    return out


__all__ = ["CARELESS_ERROR", "STRATEGIES", "TRUTH_RULES", "Round", "SimulatedUser", "label_rounds",
           "labeled_annotation", "truth_of"]
