import numpy as np
import pytest

from s2i.errors import ConfigError
from s2i_eval.sim.generate import resolve_demo_ids
from s2i_eval.sim.subsets import POOL_SIZE, SUBSETS, pool_assignment, subset_rule


@pytest.mark.parametrize("name", list(SUBSETS))
def test_subset_rules_give_the_papers_level_counts(name: str) -> None:
    rule = SUBSETS[name]
    ids = rule.ids()
    assert np.all(ids % rule.modulus == rule.remainder)
    assert len(ids) == sum(rule.counts)
    levels, _ = pool_assignment(rule.task, ids)
    assert tuple(np.bincount(levels, minlength=3)) == rule.counts


@pytest.mark.parametrize("task", ["lift", "can", "square"])
def test_pool_is_mh_shaped(task: str) -> None:
    levels, ops = pool_assignment(task, np.arange(1, POOL_SIZE + 1))
    assert np.bincount(levels).tolist() == [100, 100, 100]
    assert np.bincount(ops).tolist() == [50] * 6
    assert np.all(ops // 2 == levels)  # operators 0,1 better; 2,3 okay; 4,5 worse
    # Beyond the pool, IDs wrap around; the assignment never depends on the user's seed.
    l2, o2 = pool_assignment(task, np.arange(301, 601))
    assert np.array_equal(l2, levels) and np.array_equal(o2, ops)


def test_subset_validation() -> None:
    with pytest.raises(ConfigError, match="unknown subset"):
        subset_rule("lift-11")
    with pytest.raises(ConfigError, match="belongs to task lift"):
        resolve_demo_ids("can", None, "lift-10")
    with pytest.raises(ConfigError, match="has 10 demos"):
        resolve_demo_ids(None, 5, "lift-10")
    with pytest.raises(ConfigError, match="num-demos"):
        resolve_demo_ids("lift", 0, None)
    task, ids = resolve_demo_ids(None, None, "lift-10")
    assert task == "lift" and ids.tolist() == [2, 32, 62, 92, 122, 152, 182, 212, 242, 272]
