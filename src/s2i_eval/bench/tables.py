"""Aggregate finished cells into the paper's tables: CSV, JSON, Markdown and a plot.

Per (method, setting), over seeds (paper, Tab. IV and appendix):

* **best**: the mean over seeds of each seed's best checkpoint success rate;
* **last-N**: the mean over seeds of the mean of the last N checkpoints;
* **gain**: ``(SR - SR_orig) / SR_orig`` per setting, with SR_orig from the same seeds, then
  averaged over settings; **improved**: settings with a positive gain (best checkpoint);
* **utilization**: kept steps / original steps, averaged over settings.

A gain against an Original success rate of 0 is undefined and reported as NaN (not counted).
"""

from __future__ import annotations

import csv
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterable, Mapping, Sequence

import numpy as np

from s2i_eval.bench.methods import METHODS
from s2i_eval.bench.stats import decisive_summary
from s2i.errors import DataError
from s2i.io import atomic_path

GROUP_ORDER = ("reference", "baseline", "ablation", "ours")


@dataclass
class Aggregate:
    """One (method, setting) over its seeds."""

    method: str
    setting: str
    seeds: list[int]
    best: float
    last: float
    best_std: float
    last_std: float
    utilization: float
    curve_iterations: list[int] = field(default_factory=list)
    curve: list[float] = field(default_factory=list)  # mean success over seeds per checkpoint


def _gain(sr: float, ref: float) -> float:
    return (sr - ref) / ref if ref > 0 else float("nan")


def aggregate(records: Iterable[Mapping], last_n: int) -> dict[tuple[str, str], Aggregate]:
    """Group cell records by (method, setting) and compute best / last-N over seeds."""
    groups: dict[tuple[str, str], list[Mapping]] = {}
    for r in records:
        groups.setdefault((r["method"], r["setting"]), []).append(r)
    out = {}
    for key, recs in groups.items():
        recs = sorted(recs, key=lambda r: r["seed"])
        srs = np.array([[c["success_rate"] for c in r["checkpoints"]] for r in recs], dtype=np.float64)  # (seeds, ckpts)
        if srs.ndim != 2:
            raise DataError(f"cells of {key} have different numbers of checkpoints; were they made by one profile?")
        best = srs.max(axis=1)
        last = srs[:, -last_n:].mean(axis=1)
        out[key] = Aggregate(
            method=key[0], setting=key[1], seeds=[int(r["seed"]) for r in recs],
            best=float(best.mean()), last=float(last.mean()), best_std=float(best.std()), last_std=float(last.std()),
            utilization=float(np.mean([r["utilization"] for r in recs])),
            curve_iterations=[int(c["iteration"]) for c in recs[0]["checkpoints"]], curve=srs.mean(axis=0).tolist(),
        )
    return out


def summarize(records: Sequence[Mapping], last_n: int, methods: Sequence[str] | None = None, settings: Sequence[str] | None = None) -> dict:
    """The summary: per-method rows with per-setting figures, gains and counts (JSON-ready)."""
    agg = aggregate(records, last_n)
    methods = list(methods or _ordered({m for m, _ in agg}))
    settings = list(settings or sorted({s for _, s in agg}, key=_setting_key))
    rows = []
    for m in methods:
        per = {}
        gains_b, gains_l, utils = [], [], []
        for s in settings:
            a, ref = agg.get((m, s)), agg.get(("original", s))
            if a is None:
                continue
            gb = gl = float("nan")
            if ref is not None:
                # Compare on the seeds both have, so a partial run still gives a fair gain.
                common = sorted(set(a.seeds) & set(ref.seeds))
                if common:
                    a_b, a_l = _on_seeds(records, m, s, common, last_n)
                    r_b, r_l = _on_seeds(records, "original", s, common, last_n)
                    gb, gl = _gain(a_b, r_b), _gain(a_l, r_l)
            per[s] = {"best": a.best, "last": a.last, "best_std": a.best_std, "last_std": a.last_std,
                      "gain_best": gb, "gain_last": gl, "utilization": a.utilization, "seeds": a.seeds,
                      "curve_iterations": a.curve_iterations, "curve": a.curve}
            gains_b.append(gb)
            gains_l.append(gl)
            utils.append(a.utilization)
        fin_b = [g for g in gains_b if math.isfinite(g)]
        fin_l = [g for g in gains_l if math.isfinite(g)]
        rows.append({
            "method": m, "label": METHODS[m].label if m in METHODS else m, "settings": per,
            "avg_gain_best": float(np.mean(fin_b)) if fin_b else float("nan"),
            "avg_gain_last": float(np.mean(fin_l)) if fin_l else float("nan"),
            "improved_best": int(sum(g > 0 for g in fin_b)), "improved_last": int(sum(g > 0 for g in fin_l)),
            "n_settings": len(per), "utilization": float(np.mean(utils)) if utils else float("nan"),
        })
    return {"last_n": last_n, "settings": settings, "methods": methods, "rows": rows}


def _on_seeds(records: Sequence[Mapping], method: str, setting: str, seeds: Sequence[int], last_n: int) -> tuple[float, float]:
    rs = [r for r in records if r["method"] == method and r["setting"] == setting and r["seed"] in set(seeds)]
    srs = np.array([[c["success_rate"] for c in r["checkpoints"]] for r in rs], dtype=np.float64)
    return float(srs.max(axis=1).mean()), float(srs[:, -last_n:].mean(axis=1).mean())


def _ordered(methods: set[str]) -> list[str]:
    names = list(METHODS)
    def key(m: str) -> tuple[int, int]:
        g = METHODS[m].group if m in METHODS else "ablation"
        return GROUP_ORDER.index(g), names.index(m) if m in names else len(names)
    return sorted(methods, key=key)


def _setting_key(s: str) -> tuple[int, int]:
    order = {"lift": 0, "can": 1, "square": 2}
    task, _, n = s.partition("-")
    return order.get(task, 9), int(n) if n.isdigit() else 0


def _pct(x: float) -> str:
    return "n/a" if not math.isfinite(x) else f"{100 * x:+.2f}%"


def markdown(summary: Mapping, title: str | None = None) -> str:
    """Methods x settings, "best / last-N" success rates, then average gains and utilization."""
    n = summary["last_n"]
    settings = summary["settings"]
    head = ["Method", *[_setting_label(s) for s in settings], f"Avg gain (best / last-{n})", "Improved", "Utilization"]
    lines = [f"### {title}", ""] if title else []
    lines += ["| " + " | ".join(head) + " |", "|" + "|".join(["---"] + [":-:"] * (len(head) - 1)) + "|"]
    best_of = {s: max((r["settings"][s]["best"] for r in summary["rows"] if s in r["settings"]), default=float("nan")) for s in settings}
    last_of = {s: max((r["settings"][s]["last"] for r in summary["rows"] if s in r["settings"]), default=float("nan")) for s in settings}
    for r in summary["rows"]:
        cells = [r["label"]]
        for s in settings:
            c = r["settings"].get(s)
            if c is None:
                cells.append("-")
                continue
            b = f"**{c['best']:.3f}**" if c["best"] == best_of[s] else f"{c['best']:.3f}"
            l = f"**{c['last']:.3f}**" if c["last"] == last_of[s] else f"{c['last']:.3f}"
            cells.append(f"{b} / {l}")
        if r["method"] == "original":
            cells += ["0.00% / 0.00%", "-"]
        else:
            cells += [f"{_pct(r['avg_gain_best'])} / {_pct(r['avg_gain_last'])}", f"{r['improved_best']} / {r['n_settings']}"]
        cells.append(f"{100 * r['utilization']:.2f}%")
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def ci_markdown(ci: Mapping, methods: Sequence[str]) -> str:
    """Final-checkpoint success with 95% bootstrap CIs, and each method's paired gain over Original."""
    settings = sorted(ci["settings"], key=_setting_key)
    head = ["Method", *[f"{_setting_label(s)} success" for s in settings], *[f"{_setting_label(s)} gain" for s in settings]]
    lines = ["| " + " | ".join(head) + " |", "|" + "|".join(["---"] + [":-:"] * (len(head) - 1)) + "|"]
    for m in methods:
        cells = [METHODS[m].label if m in METHODS else m]
        for s in settings:
            c = ci["settings"][s].get(m)
            cells.append("-" if c is None else f"{c['mean']:.3f} [{c['ci95'][0]:.3f}, {c['ci95'][1]:.3f}] (n={c['n_seeds']}x{c['episodes']})")
        for s in settings:
            g = ci["settings"][s].get("gains", {}).get(m)
            cells.append("-" if g is None else f"{_pct(g['mean'])} [{_pct(g['ci95'][0])}, {_pct(g['ci95'][1])}]")
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def _setting_label(s: str) -> str:
    task, _, n = s.partition("-")
    return f"{task.capitalize()}-{n}" if n else task.capitalize()


def write_csv(records: Sequence[Mapping], path: Path) -> None:
    """Long format: one row per (setting, method, seed, checkpoint)."""
    with atomic_path(path) as tmp, tmp.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["setting", "method", "seed", "iteration", "success_rate", "successes", "episodes", "mean_steps", "utilization"])
        for r in sorted(records, key=lambda r: (r["setting"], r["method"], r["seed"])):
            for c in r["checkpoints"]:
                w.writerow([r["setting"], r["method"], r["seed"], c["iteration"], f"{c['success_rate']:.4f}",
                            c["successes"], c["episodes"], f"{c['mean_steps']:.1f}", f"{r['utilization']:.4f}"])


def plot(summary: Mapping, path: Path) -> None:
    """Success rate (mean over seeds) against training iterations, one panel per setting."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    settings = summary["settings"]
    fig, axes = plt.subplots(1, len(settings), figsize=(4.2 * len(settings), 3.9), squeeze=False, layout="constrained")
    # S2I red and Original black; the others from a palette without red, so no row looks like S2I.
    others = [m for m in (r["method"] for r in summary["rows"]) if m not in ("s2i", "original")]
    palette = ["C0", "C1", "C2", "C4", "C5", "C6", "C7", "C8", "C9"]
    styles = {m: {"lw": 1.2, "color": palette[i % len(palette)]} for i, m in enumerate(others)}
    styles.update(s2i={"lw": 2.4, "color": "C3"}, original={"lw": 1.8, "color": "k"})
    for ax, s in zip(axes[0], settings):
        for r in summary["rows"]:
            c = r["settings"].get(s)
            if c is None:
                continue
            ax.plot(c["curve_iterations"], c["curve"], marker="o", ms=3, label=r["label"], **styles[r["method"]])
        ax.set_title(_setting_label(s))
        ax.set_xlabel("training iterations")
        ax.set_ylim(-0.02, 1.02)
        ax.grid(alpha=0.3)
    axes[0][0].set_ylabel("success rate (mean over seeds)")
    legend = {}  # label -> handle, over every panel (a method may have cells in one setting only)
    for ax in axes[0]:
        for h, lab in zip(*ax.get_legend_handles_labels()):
            legend.setdefault(lab, h)
    fig.legend(list(legend.values()), list(legend), fontsize=7, loc="outside lower center", ncol=min(4, max(1, len(legend))))
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=120, format="png")
    plt.close(fig)


def write_all(records: Sequence[Mapping], out: Path, last_n: int, title: str | None = None,
              methods: Sequence[str] | None = None, settings: Sequence[str] | None = None) -> dict:
    """Write ``results.csv``, ``summary.json``, ``ci.json`` (:func:`s2i_eval.bench.stats.decisive_summary`),
    ``table.md`` and ``success.png`` into ``out``."""
    if not records:
        raise DataError(f"no finished cells under {out}; run the benchmark first")
    out = Path(out)
    summary = summarize(records, last_n, methods, settings)
    write_csv(records, out / "results.csv")
    with atomic_path(out / "summary.json") as tmp:
        tmp.write_text(json.dumps(summary, indent=1, allow_nan=True))
    ci = decisive_summary(records, reading="last_n", last_n=last_n)
    best = decisive_summary(records, reading="best")
    with atomic_path(out / "ci.json") as tmp:
        tmp.write_text(json.dumps({**ci, "best": best}, indent=1, allow_nan=True))
    with atomic_path(out / "table.md") as tmp:
        tmp.write_text(markdown(summary, title) + f"\nMean of the last {last_n} checkpoints, 95% bootstrap CI over seeds x "
                       "start states (gain: paired with Original, by start state)\n\n" + ci_markdown(ci, summary["methods"])
                       + "\nBest checkpoint per seed, the same intervals\n\n" + ci_markdown(best, summary["methods"]))
    plot(summary, out / "success.png")
    return summary
