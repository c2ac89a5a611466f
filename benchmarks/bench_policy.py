"""The paper's policy experiment (section IV): a thin wrapper over ``s2i bench run``.

Trains BC-RNN (robomimic, as a library; profiles quick and full) or a state-based Diffusion Policy
on absolute actions (quick-dp, full-dp) on every method's processed dataset and measures success
in robosuite 1.5 from fixed start states; writes CSV / JSON / Markdown / a plot into ``--out``
and copies the summary to ``benchmarks/results/bench_policy_<profile>.json``. Interrupted runs
resume (finished cells are kept).

Usage::

    python benchmarks/bench_policy.py                          # quick profile into results/bench_quick
    python benchmarks/bench_policy.py --profile quick-dp               # Diffusion Policy into results/bench_quick-dp
    python benchmarks/bench_policy.py --profile full --out results/bench_full --workers 16
    python benchmarks/bench_policy.py --methods original,s2i --seeds 1 --iterations 1000

Equivalent CLI: ``s2i bench run --profile quick -o results/bench_quick``.
"""

from __future__ import annotations

import argparse
import json
import platform
import shutil
import time
from datetime import date
from pathlib import Path

from s2i_eval.bench import cost, protocol, tables


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--profile", default="quick", choices=sorted(protocol.PROFILES))
    ap.add_argument("--out", type=Path, default=None, help="results folder (default results/bench_<profile>)")
    ap.add_argument("--methods", default=None)
    ap.add_argument("--settings", default=None)
    ap.add_argument("--seeds", default=None)
    ap.add_argument("--iterations", type=int, default=None)
    ap.add_argument("--checkpoint-every", type=int, default=None)
    ap.add_argument("--episodes", type=int, default=None)
    ap.add_argument("--workers", type=int, default=None)
    args = ap.parse_args()

    split = lambda v: tuple(x.strip() for x in v.split(",") if x.strip()) if v else None  # noqa: E731
    prof = protocol.get_profile(
        args.profile, methods=split(args.methods), settings=split(args.settings),
        seeds=tuple(int(s) for s in split(args.seeds)) if args.seeds else None,
        iterations=args.iterations, checkpoint_every=args.checkpoint_every, episodes=args.episodes, workers=args.workers,
    )
    out = args.out or Path("results") / f"bench_{prof.name}"
    est = cost.estimate_seconds(prof)
    print(f"{prof.name}: {len(prof.cells())} cells, estimated {est['wall_s'] / 60:.0f} min for training + rollouts")
    t0 = time.perf_counter()
    records = protocol.run_profile(prof, out)
    records = [r for r in records if r["method"] in prof.methods and r["setting"] in prof.settings]
    summary = tables.write_all(records, out, prof.last_n, f"{protocol.POLICIES[prof.policy]}, profile {prof.name}", prof.methods, prof.settings)
    print(tables.markdown(summary))
    res_dir = Path(__file__).parent / "results"
    res_dir.mkdir(exist_ok=True)
    meta = {"date": date.today().isoformat(), "machine": platform.platform(), "cpus": __import__("os").cpu_count(),
            "wall_s_this_invocation": round(time.perf_counter() - t0, 1), "profile": prof.to_dict(), "out": str(out)}
    (res_dir / f"bench_policy_{prof.name}.json").write_text(json.dumps({"meta": meta, "summary": summary}, indent=1))
    shutil.copyfile(out / "table.md", res_dir / f"bench_policy_{prof.name}.md")


if __name__ == "__main__":
    main()
