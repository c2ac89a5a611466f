"""Feature statistics of LeRobot datasets, as LeRobot computes them: per episode (min, max, mean,
std, count, quantiles) and aggregated over episodes, in a running form whose memory does not grow
with the number of episodes."""

from __future__ import annotations

import warnings
from collections.abc import Callable, Mapping

import numpy as np

from s2i.errors import DataError

QUANTILES = {"q01": 0.01, "q10": 0.10, "q50": 0.50, "q90": 0.90, "q99": 0.99}


# -- stats ---------------------------------------------------------------------------------------
def feature_stats(values: np.ndarray) -> dict[str, list]:
    """LeRobot per-episode stats of (T,) or (T, D) values: min/max/mean/std/count and quantiles.

    NaN is ignored; a column with no finite value gets 0 so the JSON stays valid for strict
    parsers.
    """
    v = np.asarray(values, dtype=np.float64)
    v = v.reshape(v.shape[0], -1)
    finite = np.isfinite(v)
    qs = list(QUANTILES.values())
    if finite.all():  # the usual case, and much faster: nanquantile loops over the columns in Python
        stats = {
            "min": v.min(axis=0),
            "max": v.max(axis=0),
            "mean": v.mean(axis=0),
            "std": v.std(axis=0),
            **dict(zip(QUANTILES, np.quantile(v, qs, axis=0))),
        }
    else:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN columns: replaced by 0 below
            stats = {
                "min": np.nanmin(v, axis=0),
                "max": np.nanmax(v, axis=0),
                "mean": np.nanmean(v, axis=0),
                "std": np.nanstd(v, axis=0),
                **dict(zip(QUANTILES, np.nanquantile(v, qs, axis=0))),
            }
    out: dict[str, list] = {}
    for k, s in stats.items():
        out[k] = np.where(finite.any(axis=0), s, 0.0).astype(float).tolist()
    out["count"] = [int(v.shape[0])]
    return out


def aggregate_stats(per_episode: list[dict[str, list]]) -> dict[str, list]:
    """Dataset stats from per-episode ones: count-weighted means, pooled variance, extreme min/max.

    Quantiles are the count-weighted mean of the episodes' quantiles (an approximation, the one
    LeRobot's own aggregation makes), so no episode's frames need to be held in memory.
    """

    def arr(key: str) -> np.ndarray | None:
        if not all(key in s for s in per_episode):
            return None
        return np.array([np.asarray(s[key], dtype=np.float64) for s in per_episode])

    return _aggregate(np.array([s["count"][0] for s in per_episode], dtype=np.float64), arr)


def _aggregate(counts: np.ndarray, arr: Callable[[str], np.ndarray | None]) -> dict[str, list]:
    """:func:`aggregate_stats` from (E,) episode frame counts and ``arr(stat)``: the (E, ...)
    values of one stat of every episode (None if some episode lacks it)."""

    def need(stat: str) -> np.ndarray:
        v = arr(stat)
        if v is None:
            raise DataError(f"some episode's stats have no {stat!r}; every episode's stats need min, max, mean and std")
        return v

    w = counts / counts.sum()
    mean = np.tensordot(w, need("mean"), axes=1)
    var = np.tensordot(w, need("std") ** 2 + (need("mean") - mean) ** 2, axes=1)
    out = {
        "min": need("min").min(axis=0).tolist(),
        "max": need("max").max(axis=0).tolist(),
        "mean": mean.tolist(),
        "std": np.sqrt(var).tolist(),
        "count": [int(counts.sum())],
    }
    for k in QUANTILES:
        q = arr(k)
        if q is not None:
            out[k] = np.tensordot(w, q, axes=1).tolist()
    return out


class RunningStats:
    """:func:`aggregate_stats` of one feature, fed one episode's stats at a time (nothing per
    episode is kept): means and variances merged pairwise (Chan et al.'s update, as stable as
    the two-pass form), min/max elementwise, quantiles as count-weighted sums."""

    def __init__(self) -> None:
        self.episodes = 0
        self.complete = True  # every episode had count, min, max, mean and std
        self.n = 0.0
        self.sums: dict[str, np.ndarray] = {}

    def add(self, stats: Mapping[str, list]) -> None:
        self.episodes += 1
        if not self.complete or not all(k in stats for k in ("count", "min", "max", "mean", "std")):
            self.complete = False
            return
        c = float(stats["count"][0])
        mean, m2 = np.asarray(stats["mean"], np.float64), c * np.asarray(stats["std"], np.float64) ** 2
        lo, hi = np.asarray(stats["min"], np.float64), np.asarray(stats["max"], np.float64)
        if self.n == 0:
            self.mean, self.m2, self.min, self.max = mean, m2, lo, hi
        else:
            n = self.n + c
            delta = mean - self.mean
            self.mean = self.mean + delta * (c / n)
            self.m2 = self.m2 + m2 + delta**2 * (self.n * c / n)
            self.min, self.max = np.minimum(self.min, lo), np.maximum(self.max, hi)
        self.n += c
        for k in QUANTILES:
            if k in stats and (k in self.sums or self.episodes == 1):
                self.sums[k] = self.sums.get(k, 0.0) + c * np.asarray(stats[k], np.float64)
            else:
                self.sums.pop(k, None)  # a quantile some episode lacks is left out

    def result(self, episodes: int) -> dict[str, list] | None:
        """The dataset stats, or None unless all ``episodes`` gave complete stats."""
        if not self.complete or self.episodes != episodes or self.n == 0:
            return None
        out = {
            "min": self.min.tolist(),
            "max": self.max.tolist(),
            "mean": self.mean.tolist(),
            "std": np.sqrt(self.m2 / self.n).tolist(),
            "count": [int(self.n)],
        }
        out.update({k: (v / self.n).tolist() for k, v in self.sums.items()})
        return out
