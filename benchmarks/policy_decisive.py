"""The decisive grid's summary file, ``benchmarks/results/policy_decisive.json``, from the decisive grid's cells.

The headline is the grid at robomimic's horizon (``benchmarks/results/h400_lift10``, and
``h400_can30``: the ``decisive`` profile, 5 seeds x 50 start states, rollouts to 400 steps, 8
checkpoints over the second half of training). Per setting and method: the mean of the last 8
checkpoints per start state with its 95 % interval (``mean``, ``ci95``: the headline reading),
the best checkpoint per seed (``best``), the same last-8 mean counting successes within 200 steps
only (``within_200``), with ``horizon``, ``checkpoints`` (the iterations read) and ``last_n``;
``gains`` (last-8) and ``gains_best`` pair each method with Original by seed and start state.
``gain`` and ``s2i_against`` are those of S2I as shipped (:data:`SHIPPED`: its documented default
workflow and relabeling). ``rules`` applies docs/results.md's rules W and R to the last-8 gains
(:func:`s2i_eval.bench.stats.default_rules`): ``decided`` once their methods have every seed on
both settings.

Everything below describes the 3-seed grid before it (``"three_seed"``: 3 seeds, the last of 4
checkpoints, Lift rollouts stopped at 200 steps), whose rows of methods the new grid does not
run (AWE, DemInf, SAL, the ablations) stay the reference for those. It reads the finished cells under ``benchmarks/results/decisive/cells`` (Lift-10, 16k iterations)
and ``benchmarks/results/decisive_can/cells`` (Can-30, the same profile at 48k iterations with a
checkpoint every 16k; a profile's folder holds one configuration) and keeps those trained to
their setting's budget (Lift-10: 16k iterations, the decisive profile; Can-30: 48k, where the
budget probe's Original curve flattened, ``benchmarks/results/can_budget``). Success at the last
checkpoint with a 95 % bootstrap CI over seeds x start states, and each method's gain over
Original paired on the seeds both finished, are the library's (``s2i_eval.bench.stats.decisive_summary``,
the figures of ``s2i bench table``). The file says which cells of the grid (the six
methods x 3 seeds x 2 settings) are still missing; other methods with finished cells (ablations,
SAL, DemInf) are reported too. ``s2i_against`` gives, per setting, S2I's gain over each baseline
of the grid with that baseline as the reference, paired on the seeds both finished (the goal's
"above every baseline"). The state-based Diffusion Policy cells
(``benchmarks/results/decisive_dp``: the quick-dp profile at 12k iterations, 50 start states,
Lift-10) go under ``"diffusion"``, summarized the same way. Each method's row lists the digest of
the training set each seed used (``data_digests``); a method whose seeds trained on different
bytes (its data derived again on another machine) is flagged in the printout. The Can-30 cells of
``s2i`` trained on two label sets (the annotation was refitted on another machine before it was
committed); ``benchmarks/results/decisive_can_fixed`` holds ``s2i`` on the committed annotation
(the labels of the ``s2i_target`` cells), reported as ``s2i_fixed_labels``
(its Original cells are copies of ``decisive_can``'s and are not counted twice).
The grid's annotations were made before the roughness check beside the vote became s2i's default
(``SelectionConfig.smoothness_weight`` 1); ``benchmarks/results/decisive_rough`` (Lift-10) and
``decisive_can_rough`` (Can-30) hold ``s2i`` on annotations made with today's selector, reported as
``s2i_rough`` (and ``s2i_target`` there as ``s2i_rough_target``; Original cells copied likewise);
the true labels' variants run there (``s2i_gt_any_target``) keep their names.
``variants_against`` gives each S2I-family variant's paired gain over each baseline, as
``s2i_against`` does for ``s2i``. ``components`` is the account by component: S2I with one
component swapped at a time (relabeling rule, true labels for the selector's, no selection),
paired with the same pipeline before the swap; on Can-30 the selector's-label reference of
``speed`` is ``s2i_fixed_labels``, on the labels the other variants were trained on::

    python benchmarks/policy_decisive.py            # writes benchmarks/results/policy_decisive.json
"""

from __future__ import annotations

import argparse
import json
from datetime import date
from pathlib import Path

RESULTS = Path(__file__).resolve().parent / "results"
#: The grid at robomimic's horizon: setting -> folder, its methods, seeds and last-N window.
PROTOCOL = {"lift-10": RESULTS / "h400_lift10", "can-30": RESULTS / "h400_can30"}
PROTOCOL_METHODS = ("original", "s2i", "s2i_target", "s2i_labels10", "s2i_labels10_target", "demo_discard", "l2d_oracle")
PROTOCOL_SEEDS = (1, 42, 233, 3407, 9989)
LAST_N = 8
#: S2I as shipped: the method that follows s2i's documented default workflow and relabeling mode
#: (no labels, ``speed``; docs/results.md's Rules R and W pick them from this grid).
SHIPPED = "s2i"
THREE_SEED_SHIPPED = "s2i_rough"
BUDGET = {"lift-10": 16_000, "can-30": 48_000}
DP_BUDGET = {"lift-10": 12_000}
GRID_METHODS = ("original", "s2i", "l2d_oracle", "awe", "demo_discard", "seg_discard")
GRID_SEEDS = (1, 42, 233)
#: The account's swaps, one component at a time: (what is swapped, method, the method it is paired with).
#: ``s2i`` stands for S2I as shipped on the labels the variants share (see ``SAME_LABELS``).
COMPONENTS = (
    ("relabeling: pace for speed", "s2i_pace", "s2i"),
    ("relabeling: target for speed", "s2i_target", "s2i"),
    ("relabeling: resequence for speed", "s2i_reseq", "s2i"),
    ("labels: true for the selector's (speed)", "s2i_gt", "s2i"),
    ("labels: true for the selector's (pace)", "s2i_gt_pace", "s2i_pace"),
    ("labels: true for the selector's (target)", "s2i_gt_target", "s2i_target"),
    ("labels: any perturbed step for the 20 % threshold (target)", "s2i_gt_any_target", "s2i_gt_target"),
    ("labels: true, any perturbed step, for the selector's (target)", "s2i_gt_any_target", "s2i_target"),
    ("selection: every segment for the flagged ones (target)", "opt_all_target", "s2i_target"),
    ("selection: the roughness check beside the vote (speed)", "s2i_rough", "s2i"),
    ("selection: the roughness check beside the vote (target)", "s2i_rough_target", "s2i_target"),
)
#: Folder of S2I as shipped on the committed Can-30 annotation, and the name its ``s2i`` cells get.
SAME_LABELS = ((RESULTS / "decisive_can_fixed",), "s2i_fixed_labels")
#: Folders of ``s2i`` on annotations made with today's selector (the roughness check on), and their name.
ROUGH = ((RESULTS / "decisive_rough", RESULTS / "decisive_can_rough"), "s2i_rough")


def pct(gain: dict) -> str:
    """A gain and its interval in percent, as the printout gives them."""
    return f"{100 * gain['mean']:+.1f}% [{100 * gain['ci95'][0]:+.1f}, {100 * gain['ci95'][1]:+.1f}]"


def paired(method: str, reference: str, rows: list[dict], **reading) -> dict[str, dict]:
    """{setting: paired gain of ``method`` over ``reference``} on the seeds both finished."""
    from s2i_eval.bench.stats import decisive_summary

    pair = [r for r in rows if r["method"] in (method, reference)]
    return {setting: entry["gains"][method]
            for setting, entry in decisive_summary(pair, reference=reference, **reading)["settings"].items()
            if method in entry.get("gains", {})}


def protocol_summary() -> dict:
    """The grid at robomimic's horizon, as the module docstring gives it."""
    from s2i_eval.bench.protocol import cell_records
    from s2i_eval.bench.stats import decisive_summary

    records = [r for setting, folder in PROTOCOL.items() for r in cell_records(folder) if r["setting"] == setting]
    done = {(r["setting"], r["method"], int(r["seed"])) for r in records}
    missing = [f"{s}/{m}/seed_{k}" for s in PROTOCOL for m in PROTOCOL_METHODS for k in PROTOCOL_SEEDS
               if (s, m, k) not in done]
    last_n = {"reading": "last_n", "last_n": LAST_N}
    summary = decisive_summary(records, **last_n)
    best = decisive_summary(records, reading="best")["settings"]
    within = decisive_summary(records, **last_n, within=200)["settings"]
    for setting, entry in summary["settings"].items():
        for method, row in entry.items():
            if method in ("gains", "gain"):
                continue
            mine = sorted((r for r in records if (r["setting"], r["method"]) == (setting, method)), key=lambda r: int(r["seed"]))
            row.update(
                best={k: best[setting][method][k] for k in ("mean", "ci95")},
                within_200={k: within[setting][method][k] for k in ("mean", "ci95")},
                horizon=mine[0]["horizon"], last_n=LAST_N,
                checkpoints=[c["iteration"] for c in mine[0]["checkpoints"]][-LAST_N:],
                utilization=mine[0]["utilization"],
                data_digests={str(r["seed"]): r.get("data_digest") for r in mine},
                machines=sorted({f"{r['machine']['cpu']} (family {r['machine']['cpu_family']})" for r in mine
                                 if "machine" in r}),
            )
        entry["gains_best"] = best[setting].get("gains", {})
        entry.pop("gain", None)
        if SHIPPED in entry.get("gains", {}):
            entry["gain"] = entry["gains"][SHIPPED]
    against: dict[str, dict] = {}
    variants: dict[str, dict] = {}
    for method in sorted({r["method"] for r in records if r["method"].startswith("s2i")}):
        for baseline in ("demo_discard", "l2d_oracle"):
            for setting, gain in paired(method, baseline, records, **last_n).items():
                (against if method == SHIPPED else variants.setdefault(method, {})).setdefault(setting, {})[baseline] = gain
    return {**summary, "shipped": SHIPPED, "s2i_against": against, "variants_against": variants,
            "rules": rules(summary["settings"]),
            "complete": not missing, "missing": missing, "seeds": list(PROTOCOL_SEEDS),
            "folders": {s: str(f.relative_to(RESULTS.parent.parent)) for s, f in PROTOCOL.items()}}


def rules(settings: dict) -> dict:
    """Rules W and R of docs/results.md applied to the last-N gains; ``decided`` once every method
    they compare has all of ``PROTOCOL_SEEDS`` on every setting (until then the picks are provisional)."""
    from s2i_eval.bench.stats import RULE_METHODS, RULE_SETTINGS, default_rules

    gains = {s: {m: g["mean"] for m, g in settings.get(s, {}).get("gains", {}).items()} for s in RULE_SETTINGS}
    seeds = [settings.get(s, {}).get("gains", {}).get(m, {}).get("seeds", [])
             for s in RULE_SETTINGS for modes in RULE_METHODS.values() for m in modes.values()]
    return {**default_rules(gains), "decided": all(sorted(k) == sorted(PROTOCOL_SEEDS) for k in seeds)}


def three_seed_summary(cells: list[Path], dp_cells: Path) -> dict:
    """The 3-seed grid before robomimic's horizon, as the module docstring's second part gives it."""
    from s2i_eval.bench.protocol import cell_records
    from s2i_eval.bench.stats import decisive_summary

    def at_budget(folders: list[Path], budget: dict[str, int]) -> list[dict]:
        return [r for folder in folders for r in cell_records(folder)
                if r["setting"] in budget and max(c["iteration"] for c in r["checkpoints"]) == budget[r["setting"]]]

    records = at_budget(cells, BUDGET)
    for folders, renamed in (SAME_LABELS, ROUGH):
        # On the selector's labels s2i -> s2i_rough, s2i_target -> s2i_rough_target; the true labels'
        # variants keep their names (the labels do not come from the annotation); Original cells are copies.
        records += [{**r, "method": r["method"] if r["method"].startswith("s2i_gt") else renamed + r["method"][len("s2i"):]}
                    for r in at_budget(list(folders), BUDGET) if r["method"].startswith("s2i")]
    name = SAME_LABELS[1]
    dp_records = at_budget([dp_cells], DP_BUDGET)
    done = {(r["setting"], r["method"], int(r["seed"])) for r in records}
    missing = [f"{s}/{m}/seed_{k}" for s in BUDGET for m in GRID_METHODS for k in GRID_SEEDS if (s, m, k) not in done]
    summary = decisive_summary(records)
    for setting, entry in summary["settings"].items():
        for method, row in entry.items():
            if method not in ("gains", "gain"):
                mine = [r for r in records if (r["setting"], r["method"]) == (setting, method)]
                row["utilization"] = mine[0]["utilization"]
                # Training sets derived on different machines can differ (a refitted segment model
                # labels differently): say which seeds trained on which bytes.
                row["data_digests"] = {str(r["seed"]): r.get("data_digest") for r in sorted(mine, key=lambda r: int(r["seed"]))}
    def versus(method: str) -> dict[str, dict]:
        """{setting: {baseline: paired gain of ``method`` over it}}: the goal's "above every baseline"."""
        out: dict[str, dict] = {}
        for baseline in (m for m in GRID_METHODS if m not in ("original", "s2i")):
            for setting, gain in paired(method, baseline, records).items():
                out.setdefault(setting, {})[baseline] = gain
        return out

    components: dict[str, dict] = {}
    for setting in summary["settings"]:
        here = [r for r in records if r["setting"] == setting]
        if any(r["method"] == name for r in here):
            # S2I as shipped on the labels the variants were trained on.
            here = [{**r, "method": "s2i"} if r["method"] == name else r for r in here if r["method"] != "s2i"]
        for swap, method, reference in COMPONENTS:
            if gain := paired(method, reference, here).get(setting):
                components.setdefault(setting, {})[swap] = {"method": method, "reference": reference, **gain}

    # The headline is S2I as it shipped then: the roughness check on, speed relabeling (s2i_rough).
    against = versus(THREE_SEED_SHIPPED)
    for entry in summary["settings"].values():
        entry.pop("gain", None)
        if THREE_SEED_SHIPPED in entry.get("gains", {}):
            entry["gain"] = entry["gains"][THREE_SEED_SHIPPED]
    variants = sorted({r["method"] for r in records if r["method"].startswith("s2i")} - {THREE_SEED_SHIPPED})
    variants_against = {m: v for m in variants if (v := versus(m))}
    result = {
        **summary,
        "s2i_against": against,
        "variants_against": variants_against,
        "components": components,
        "complete": not missing,
        "missing": missing,
        "budget_iterations": BUDGET,
        "policy": "bc_rnn",
        "shipped": THREE_SEED_SHIPPED,
        "protocol": "3 seeds x 50 start states, the last of 4 checkpoints; rollouts to 200 steps (Lift), 400 (Can)",
    }
    if dp_records:
        result["diffusion"] = {**decisive_summary(dp_records), "budget_iterations": DP_BUDGET,
                               "policy": "diffusion (state-based, absolute actions; the quick-dp U-Net)"}
    return result


def show(summary: dict, label: str) -> None:
    for setting, entry in sorted(summary["settings"].items()):
        for method, row in entry.items():
            if method in ("gains", "gain", "gains_best"):
                continue
            gain = entry.get("gains", {}).get(method)
            g = f"  gain {pct(gain)}" if gain else ""
            b = f"  best {row['best']['mean']:.3f}" if "best" in row else ""
            digests = set(row.get("data_digests", {}).values())
            mixed = f"  ({len(digests)} training sets: {row['data_digests']})" if len(digests) > 1 else ""
            print(f"{label:10s} {setting:8s} {method:20s} {row['mean']:.3f} [{row['ci95'][0]:.3f}, {row['ci95'][1]:.3f}] "
                  f"n={row['n_seeds']}x{row['episodes']}{b}{g}{mixed}")
    for method, table in [(summary.get("shipped", "s2i"), summary["s2i_against"]), *summary["variants_against"].items()]:
        for setting, gains in sorted(table.items()):
            for baseline, g in gains.items():
                print(f"{label:10s} {setting:8s} {method} against {baseline}: {pct(g)} on seeds {g['seeds']}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cells", type=Path, nargs="+", default=[RESULTS / "decisive", RESULTS / "decisive_can"],
                    help="the 3-seed grid's output folders (a missing one holds no cells)")
    ap.add_argument("--dp-cells", type=Path, default=RESULTS / "decisive_dp",
                    help="the Diffusion Policy cells' folder (a missing one holds no cells)")
    ap.add_argument("--out", type=Path, default=RESULTS / "policy_decisive.json")
    args = ap.parse_args()
    from s2i.io import atomic_path

    result = {**protocol_summary(), "policy": "bc_rnn", "date": str(date.today()),
              "command": "python benchmarks/policy_decisive.py",
              "three_seed": three_seed_summary(args.cells, args.dp_cells)}
    with atomic_path(args.out) as tmp:
        tmp.write_text(json.dumps(result, indent=1))
    show(result, "h400")
    r = result["rules"]
    print(f"rules W and R ({'decided' if r['decided'] else 'provisional: seeds or a setting missing'}): "
          f"G {', '.join(f'{m} {100 * g:+.1f}%' for m, g in r['G'].items()) or 'none yet'}; "
          f"workflow {r['workflow']}, relabeling {r['relabel_mode']} ({r['method']})")
    show(result["three_seed"], "3-seed")
    for setting, swaps in sorted(result["three_seed"]["components"].items()):
        for swap, g in swaps.items():
            print(f"{'3-seed':10s} {setting:8s} {swap}: {pct(g)} on seeds {g['seeds']}")
    print(f"{len(result['missing'])} cells of the grid at robomimic's horizon missing "
          f"({len(result['three_seed']['missing'])} of the 3-seed grid); wrote {args.out}")

if __name__ == "__main__":
    main()
