"""The paper's subsets (appendix, "Demonstration Selection Rules") over an MH-like pool of demo IDs.

robomimic's MH datasets hold 300 demos per task (``demo_1`` .. ``demo_300``) from 6 operators, 2
per level, 50 demos each. The paper picks IDs by a modular rule per subset and reports how many
better / okay / worse demos each rule yields. Here every task has a fixed pool of 300 IDs whose
levels and operators are assigned once (independent of the user's seed, like a recorded
dataset) so that the rules give exactly the paper's counts:

============  =============  ======  ====  =====
subset        rule           better  okay  worse
============  =============  ======  ====  =====
lift-10       ID mod 30 = 2  4       2     4
lift-30       ID mod 10 = 1  10      10    10
can-30        ID mod 10 = 1  10      10    10
can-100       ID mod 3 = 1   34      34    32
square-50     ID mod 6 = 1   18      16    16
square-150    ID mod 2 = 0   50      50    50
============  =============  ======  ====  =====

Beyond 300, ID ``k`` takes the level and operator of ID ``(k - 1) % 300 + 1``.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

from s2i.errors import ConfigError
from s2i_eval.sim.env import TASK_CODES, task_spec
from s2i_eval.sim.families import LEVELS, OPERATORS_PER_LEVEL

POOL_SIZE = 300


@dataclass(frozen=True)
class SubsetRule:
    """IDs ``i`` in 1..300 with ``i % modulus == remainder``; ``counts`` per level (paper's table)."""

    name: str
    task: str
    modulus: int
    remainder: int
    counts: tuple[int, int, int]

    def ids(self) -> np.ndarray:
        """(N,) int64 demo IDs of the subset, ascending."""
        ids = np.arange(1, POOL_SIZE + 1)
        return ids[ids % self.modulus == self.remainder]


SUBSETS: dict[str, SubsetRule] = {
    r.name: r
    for r in (
        SubsetRule("lift-10", "lift", 30, 2, (4, 2, 4)),
        SubsetRule("lift-30", "lift", 10, 1, (10, 10, 10)),
        SubsetRule("can-30", "can", 10, 1, (10, 10, 10)),
        SubsetRule("can-100", "can", 3, 1, (34, 34, 32)),
        SubsetRule("square-50", "square", 6, 1, (18, 16, 16)),
        SubsetRule("square-150", "square", 2, 0, (50, 50, 50)),
    )
}


def subset_rule(name: str) -> SubsetRule:
    if name not in SUBSETS:
        raise ConfigError(f"unknown subset {name!r}; choose one of {', '.join(SUBSETS)}")
    return SUBSETS[name]


def _cost(levels: np.ndarray, rules: list[SubsetRule], members: list[np.ndarray]) -> int:
    cost = 0
    for rule, m in zip(rules, members):
        counts = np.bincount(levels[m], minlength=len(LEVELS))
        cost += int(np.sum((counts - np.asarray(rule.counts)) ** 2))
    return cost


@functools.lru_cache(maxsize=None)
def _pool(task: str) -> tuple[np.ndarray, np.ndarray]:
    task = task_spec(task).key
    rules = [r for r in SUBSETS.values() if r.task == task]
    ids = np.arange(1, POOL_SIZE + 1)
    members = [ids % r.modulus == r.remainder for r in rules]
    rng = np.random.default_rng([TASK_CODES[task], 300])
    per_level = POOL_SIZE // len(LEVELS)
    levels = rng.permutation(np.repeat(np.arange(len(LEVELS)), per_level))
    cost = _cost(levels, rules, members)
    # Swap search: swapping two IDs keeps 100 per level; accept swaps that do not raise the cost.
    for _ in range(20000):
        if cost == 0:
            break
        i, j = rng.integers(0, POOL_SIZE, size=2)
        if levels[i] == levels[j]:
            continue
        levels[i], levels[j] = levels[j], levels[i]
        new = _cost(levels, rules, members)
        if new <= cost:
            cost = new
        else:
            levels[i], levels[j] = levels[j], levels[i]
    operators = np.empty(POOL_SIZE, dtype=np.int64)
    for lv in range(len(LEVELS)):
        idx = rng.permutation(np.flatnonzero(levels == lv))
        for k, part in enumerate(np.array_split(idx, OPERATORS_PER_LEVEL)):
            operators[part] = lv * OPERATORS_PER_LEVEL + k
    levels.setflags(write=False)
    operators.setflags(write=False)
    return levels, operators


def pool_assignment(task: str, demo_ids: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Level index (into :data:`LEVELS`) and operator id (0..5) of each demo ID, both (N,) int64."""
    ids = np.asarray(demo_ids, dtype=np.int64)
    if ids.size and ids.min() < 1:
        raise ConfigError("demo IDs start at 1 (demo_1, as in robomimic's MH datasets)")
    levels, operators = _pool(task)
    k = (ids - 1) % POOL_SIZE
    return levels[k], operators[k]
