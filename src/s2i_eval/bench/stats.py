"""Confidence intervals for policy success rates, paired by seed and start state.

A method's evaluation at one checkpoint is a (seeds, episodes) array of successes: each seed
trains its own policy, and episode j of every seed starts from the same fixed start state for
every method (paper, appendix A). The interval comes from a two-level bootstrap that resamples
seeds (training noise) and, inside them, start states (evaluation noise). Gains over Original
resample *the same* seeds and start states for both methods, so the pairing by start state, which
removes much of the evaluation noise from a difference, is kept.

``gain = (SR - SR_orig) / SR_orig``, the paper's relative gain (section IV-A).
"""

from __future__ import annotations

import numpy as np

from s2i.errors import DataError

#: Bootstrap resamples; 10k puts the Monte-Carlo error of a 95% bound near 0.002.
N_BOOT = 10_000


def _check(success: np.ndarray, name: str) -> np.ndarray:
    s = np.asarray(success, dtype=np.float64)
    if s.ndim != 2 or s.shape[0] < 1 or s.shape[1] < 1:
        raise DataError(f"{name}: successes must be a (seeds, episodes) array, got shape {s.shape}")
    return s


def _resample(n_seeds: int, n_episodes: int, n_boot: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """(B, S) seed draws and (B, S, E) start-state draws of a two-level bootstrap."""
    rng = np.random.default_rng(seed)
    seeds = rng.integers(0, n_seeds, size=(n_boot, n_seeds))
    episodes = rng.integers(0, n_episodes, size=(n_boot, n_seeds, n_episodes))
    return seeds, episodes


def _boot_means(s: np.ndarray, seeds: np.ndarray, episodes: np.ndarray) -> np.ndarray:
    """(B,) means of ``s`` (S, E) under the draws of :func:`_resample`."""
    return s[seeds[..., None], episodes].mean(axis=(1, 2))


def success_ci(success: np.ndarray, n_boot: int = N_BOOT, seed: int = 0, level: float = 0.95) -> dict:
    """Mean success and its percentile-bootstrap interval.

    Args:
        success: (S, E) successes (bool or 0/1) of S seeds on E start states.

    Returns:
        ``{"mean", "ci95": [low, high], "n_seeds", "episodes"}`` (fractions).
    """
    s = _check(success, "success")
    seeds, episodes = _resample(*s.shape, n_boot, seed)
    boot = _boot_means(s, seeds, episodes)
    lo, hi = np.quantile(boot, [(1 - level) / 2, (1 + level) / 2])
    return {"mean": float(s.mean()), "ci95": [float(lo), float(hi)], "n_seeds": int(s.shape[0]), "episodes": int(s.shape[1])}


def gain_ci(success: np.ndarray, reference: np.ndarray, n_boot: int = N_BOOT, seed: int = 0, level: float = 0.95) -> dict:
    """Relative gain over ``reference`` with a paired bootstrap interval.

    Args:
        success, reference: (S, E) successes of the method and of Original, row i from the same
            seed and column j from the same start state in both.

    Returns:
        ``{"mean", "ci95": [low, high]}``; NaN where the reference's success is 0 (gain undefined);
        resamples whose reference mean is 0 are left out of the interval.
    """
    s, r = _check(success, "success"), _check(reference, "reference")
    if s.shape != r.shape:
        raise DataError(f"a paired gain needs equal (seeds, episodes) shapes, got {s.shape} and {r.shape}")
    ref_mean = r.mean()
    point = (s.mean() - ref_mean) / ref_mean if ref_mean > 0 else float("nan")
    seeds, episodes = _resample(*s.shape, n_boot, seed)
    bs, br = _boot_means(s, seeds, episodes), _boot_means(r, seeds, episodes)
    ok = br > 0
    if not ok.any():
        return {"mean": float(point), "ci95": [float("nan"), float("nan")]}
    g = (bs[ok] - br[ok]) / br[ok]
    lo, hi = np.quantile(g, [(1 - level) / 2, (1 + level) / 2])
    return {"mean": float(point), "ci95": [float(lo), float(hi)]}


#: How a cell's checkpoints become one figure per start state (paper, section IV-A): the mean
#: over the last N evaluated checkpoints, the best checkpoint, or the last one.
READINGS = ("last_n", "best", "last")


def _successes(ck: dict, within: int | None) -> np.ndarray:
    """(E,) successes of one checkpoint; with ``within``, success at step <= ``within`` only."""
    s = np.asarray(ck["success"], dtype=bool)
    if within is None:
        return s
    if "steps" not in ck:
        raise DataError(f"checkpoint {ck['iteration']} has no per-episode steps: success within {within} steps is unknown")
    return s & (np.asarray(ck["steps"]) <= within)


def success_matrix(
    records, checkpoint: int | None = None, reading: str = "last", last_n: int = 1, within: int | None = None
) -> tuple[np.ndarray, list[int]]:
    """(S, E) success of one (method, setting)'s cell records, one row per seed (ordered by
    seed, so two methods' matrices pair up when they have the same seeds).

    Args:
        checkpoint: this iteration alone (``reading`` is then ignored).
        reading: ``"last"`` (the last checkpoint), ``"last_n"`` (per start state, the mean over the
            last ``last_n`` checkpoints: a share, not a 0/1), ``"best"`` (per seed, the checkpoint
            with the highest success rate, the earliest on a tie), all among the checkpoints
            evaluated on the cell's full set of start states.
        within: count a success only if it came within this many steps (a shorter horizon, read
            from the same rollouts).
    """
    if reading not in READINGS:
        raise DataError(f"reading must be one of {', '.join(READINGS)}, got {reading!r}")
    recs = sorted(records, key=lambda r: r["seed"])
    if not recs:
        raise DataError("no cell records to aggregate")
    rows = []
    for r in recs:
        cks = r["checkpoints"]
        label = f"cell {r['method']}/{r['setting']}/seed {r['seed']}"
        if checkpoint is not None:
            ck = next((c for c in cks if c["iteration"] == checkpoint), None)
            if ck is None:
                raise DataError(f"{label} has no checkpoint at {checkpoint}")
            rows.append(_successes(ck, within).astype(np.float64))
            continue
        full = [c for c in cks if len(c["success"]) == len(cks[-1]["success"])]  # early checkpoints may have fewer
        if reading == "last_n":
            if len(full) < last_n:
                raise DataError(f"{label} has {len(full)} checkpoints on its full start states, fewer than last_n = {last_n}")
            rows.append(np.mean([_successes(c, within) for c in full[-last_n:]], axis=0))
        elif reading == "best":
            per_ck = [_successes(c, within) for c in full]
            rows.append(per_ck[int(np.argmax([x.mean() for x in per_ck]))].astype(np.float64))
        else:
            rows.append(_successes(cks[-1], within).astype(np.float64))
    if len({len(x) for x in rows}) != 1:
        raise DataError("cells of one method were evaluated on different numbers of start states")
    return np.asarray(rows, dtype=np.float64), [int(r["seed"]) for r in recs]


def decisive_summary(
    records, reference: str = "original", checkpoint: int | None = None, seed: int = 0,
    reading: str = "last", last_n: int = 1, within: int | None = None,
) -> dict:
    """``{"settings": {setting: {method: success_ci(...), ..., "gains": {method: gain_ci(...)}, "gain": ...}}}``.

    Every method is compared with ``reference`` on the seeds both have finished; ``gain`` repeats
    S2I's entry of ``gains``. ``checkpoint``, ``reading``, ``last_n`` and ``within`` choose the
    figure per start state (:func:`success_matrix`).
    """
    groups: dict[tuple[str, str], list] = {}
    for r in records:
        if not all("success" in c for c in r["checkpoints"]):  # no per-start-state results: no interval
            continue
        groups.setdefault((r["setting"], r["method"]), []).append(r)

    def matrix(recs):
        return success_matrix(recs, checkpoint, reading, last_n, within)

    out: dict[str, dict] = {}
    for (setting, method), recs in sorted(groups.items()):
        m, seeds = matrix(recs)
        entry = out.setdefault(setting, {})
        entry[method] = {**success_ci(m, seed=seed), "seeds": seeds}
        ref_recs = groups.get((setting, reference))
        if method == reference or ref_recs is None:
            continue
        common = sorted(set(seeds) & {int(r["seed"]) for r in ref_recs})
        if not common:
            continue
        a, _ = matrix([r for r in recs if r["seed"] in common])
        b, _ = matrix([r for r in ref_recs if r["seed"] in common])
        if a.shape == b.shape:
            entry.setdefault("gains", {})[method] = {**gain_ci(a, b, seed=seed), "seeds": common}
    for entry in out.values():  # the headline: S2I's gain (the paper's figure)
        if "s2i" in entry.get("gains", {}):
            entry["gain"] = entry["gains"]["s2i"]
    return {"settings": out, "reference": reference, "checkpoint": reading if checkpoint is None else checkpoint,
            "last_n": last_n, "within": within}


#: Rules R and W of docs/results.md ("Policy benchmark at robomimic's horizon"), written before
#: the runs: the workflow (labels or none) and, inside it, the relabeling mode, each by the mean
#: over ``RULE_SETTINGS`` of the last-N point gain over Original.
RULE_SETTINGS = ("lift-10", "can-30")
RULE_MARGIN = 0.02
RULE_METHODS = {
    "none": {"speed": "s2i", "target": "s2i_target"},
    "labels": {"speed": "s2i_labels10", "target": "s2i_labels10_target"},
}


def default_rules(gains: dict[str, dict[str, float]]) -> dict:
    """Rule W, then rule R inside the workflow it picks.

    Args:
        gains: ``{setting: {method: gain}}``, point gains over Original.

    Returns:
        ``{"G": {method: mean gain over RULE_SETTINGS}, "W": {"labels", "none"}, "workflow",
        "relabel_mode", "method"}``; the picks are None while a method of ``RULE_METHODS`` lacks
        a setting.
    """
    methods = [m for modes in RULE_METHODS.values() for m in modes.values()]
    g = {
        m: float(np.mean([gains[s][m] for s in RULE_SETTINGS]))
        for m in methods
        if all(m in gains.get(s, {}) for s in RULE_SETTINGS)
    }
    out: dict = {"G": g, "W": None, "workflow": None, "relabel_mode": None, "method": None}
    if len(g) < len(methods):
        return out
    w = {flow: max(g[m] for m in modes.values()) for flow, modes in RULE_METHODS.items()}
    flow = "labels" if w["labels"] - w["none"] >= RULE_MARGIN else "none"
    speed, target = (g[RULE_METHODS[flow][mode]] for mode in ("speed", "target"))
    mode = "target" if abs(speed - target) < RULE_MARGIN or target > speed else "speed"
    return {**out, "W": w, "workflow": flow, "relabel_mode": mode, "method": RULE_METHODS[flow][mode]}
