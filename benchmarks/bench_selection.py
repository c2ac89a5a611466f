"""Segment selection (paper, section III-C) against known per-segment ground truth.

For each backbone and each number of expert demos (default 1, 3, 5): fit a ``SegmentSelector`` on
the expert demos' segments, label every segment of the mixed-quality dataset, and report
segment-level accuracy, and precision / recall / F1 of the *low-quality* class (the class S2I
sends to trajectory optimization), plus the seconds of each stage.

Sources (``--source``):

* ``synthetic`` (default, no simulator): ``s2i_eval.testing.demos`` -- Lift- or Can-like paths
  from minimum-jerk moves, half of the demos with operator errors (wobble, detour, hesitation,
  jitter, overshoot); ground truth = the steps that deviate, a segment is low quality when at
  least max(5, 20 %) of its steps do. The experts are separate clean demos.
* ``sim``: a dataset written by ``s2i sim generate ... --expert-demos M`` (robosuite operators);
  ``--data X.hdf5`` with ``X.gt.hdf5`` beside it, experts from ``X_expert.hdf5`` (or
  ``--experts-data``). Ground truth: ``s2i_eval.sim.segment_ground_truth`` (> 20 % of steps flagged).

Suite mode (``--seeds`` and/or several ``--data LABEL=PATH``, sim only): every dataset x expert
count x seed of ``SelectionConfig`` (the seed of ``s2i run``) is one fit; it reports low-quality F1,
precision, recall per dataset, per level (F1 and the false-alarm rate = share of truly-clean
segments labeled low, ``better`` demos separately), mean, std and min-max over the seeds, and the
F1 under a second ground-truth rule (>= max(5 steps, 20 %) flagged). Results are rewritten after
every fit (a killed run keeps what it measured). Family A = ``s2i sim generate --subset ...``,
family B = ``s2i sim generate --family b`` (a separately written operator model, test only)::

    python benchmarks/bench_selection.py --source sim --seeds 0 1 2 --experts 3 1 5 \
        --data can/A=can_a.hdf5 can/B=can_b.hdf5 --out benchmarks/results/bench_selection_families.json

Segments come from ``s2i.segmentation`` with its defaults, as the pipeline does. Torch runs on
``--threads`` threads (default 2). Times are wall-clock seconds (other jobs on the machine inflate
them).

Usage:
    python benchmarks/bench_selection.py [--source synthetic|sim] [--task lift|can]
        [--experts 1 3 5] [--backbones small] [--epochs N] [--out benchmarks/results/bench_selection.json]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import platform
import sys
import time
from datetime import date
from pathlib import Path

import numpy as np

from s2i_eval.selection import low_quality_metrics
from suite_selection import fit_overrides  # the module beside this script (its folder is on the import path)

ROOT = Path(__file__).resolve().parents[1]


def load_synthetic(task: str, n_demos: int, low_fraction: float, max_experts: int, seed: int):
    """(expert episodes, mixed episodes, per-mixed-episode function boundaries -> (S,) bool low)."""
    from s2i_eval.testing.demos import make_demo, mixed_dataset, segment_ground_truth

    rng = np.random.default_rng(seed + 10_000)  # experts from a stream disjoint from the mixed set's
    experts = [make_demo(task, rng, f"expert_{i}").episode for i in range(max_experts)]
    mixed = mixed_dataset(task, n_demos, low_fraction, seed)
    truth = {d.episode.name: (lambda b, d=d: segment_ground_truth(d.low_steps, b) == 0) for d in mixed}
    return experts, [d.episode for d in mixed], truth


def load_sim(data: Path, experts_data: Path | None, max_experts: int):
    from s2i.formats import open_dataset
    from s2i_eval.sim import load_ground_truth, segment_ground_truth

    experts_data = experts_data or data.with_name(data.stem + "_expert.hdf5")
    gt = load_ground_truth(data.with_suffix(".gt.hdf5"))
    with open_dataset(experts_data) as r:
        experts = list(r.episodes(r.names[:max_experts]))
    with open_dataset(data) as r:
        mixed = list(r.episodes())
    truth = {ep.name: (lambda b, name=ep.name: segment_ground_truth(gt, name, b)) for ep in mixed}
    return experts, mixed, truth


def step_times(args: argparse.Namespace) -> int:
    """Seconds per training step (forward + backward + SGD step) of each backbone, state-based
    inputs (2 views + profile = 9 start channels, shared white end image), 3 timed steps after
    one warm-up step."""
    import torch

    from s2i.selection import SelectionConfig
    from s2i.selection.model import SegmentEncoder
    from s2i.selection.train import supcon_two_class_loss

    rows = []
    for backbone in ("small", "resnet18", "resnet50"):
        for size, batch in ((64, 64), (128, 32)):
            cfg = SelectionConfig(backbone=backbone, image_size=size, batch_size=batch)
            torch.manual_seed(0)
            model = SegmentEncoder(cfg, 9, 3)
            opt = torch.optim.SGD(model.parameters(), lr=cfg.lr)
            x = torch.randint(0, 256, (batch, 9, size, size), dtype=torch.uint8)
            y = torch.arange(batch) % 2 == 0
            wall, cpu = [], []
            for i in range(4):
                t0, c0 = time.perf_counter(), time.process_time()
                loss = supcon_two_class_loss(model(x), y, cfg.temperature)
                opt.zero_grad()
                loss.backward()
                opt.step()
                if i:
                    wall.append(time.perf_counter() - t0)
                    cpu.append(time.process_time() - c0)
            # CPU seconds (all threads) are less sensitive to other jobs on the machine than wall
            # seconds; on an idle machine wall ~ cpu / threads.
            per_step, cpu_step = float(np.median(wall)), float(np.median(cpu))
            # One fit = epochs x (3 demos x 1,000 samples / batch) steps.
            steps = cfg.epochs * (3000 // batch)
            rows.append({"backbone": backbone, "image_size": size, "batch": batch, "wall_s_per_step": per_step,
                         "cpu_s_per_step": cpu_step, "train_steps_3_demos": steps,
                         "train_wall_s_3_demos": per_step * steps, "train_cpu_s_3_demos": cpu_step * steps})
            print(f"{backbone:>8} {size:>3} px batch {batch:>2}: {per_step:.2f} s/step wall, {cpu_step:.2f} CPU-s/step; "
                  f"{steps} steps (3 demos, {cfg.epochs} epochs) ~ {per_step * steps:.0f} s wall", flush=True)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps({"benchmark": "bench_selection --step-times", "date": date.today().isoformat(),
                                    "threads": args.threads, "rows": rows}, indent=2))
    print(f"wrote {args.out}")
    return 0


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--source", choices=("synthetic", "sim"), default="synthetic")
    ap.add_argument("--task", choices=("lift", "can"), default="lift", help="synthetic task")
    ap.add_argument("--demos", type=int, default=30, help="synthetic: mixed demos")
    ap.add_argument("--low-fraction", type=float, default=0.5, help="synthetic: share of demos with errors")
    ap.add_argument("--data", nargs="+", default=None,
                    help="sim: the mixed dataset (X.hdf5, with X.gt.hdf5); several as LABEL=PATH run the suite")
    ap.add_argument("--experts-data", type=Path, help="sim: the expert dataset (default X_expert.hdf5)")
    ap.add_argument("--experts", type=int, nargs="+", default=[1, 3, 5], help="numbers of expert demos")
    ap.add_argument("--backbones", nargs="+", default=["small"], choices=("small", "resnet18", "resnet50"))
    ap.add_argument("--epochs", type=int, default=None, help="override SelectionConfig.epochs")
    ap.add_argument("--image-size", type=int, default=None, help="override SelectionConfig.image_size")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--image-keys", nargs="+", default=[],
                    help="sim suite: camera keys to judge on (data from `s2i sim generate --images`); the path "
                         "is projected with the cameras the simulator recorded")
    ap.add_argument("--set", nargs="+", default=[], metavar="KEY=JSON",
                    help="override SelectionConfig fields, e.g. --set context_length=15 'path_frame=\"chord\"'")
    ap.add_argument("--seeds", type=int, nargs="+", default=None,
                    help="suite: SelectionConfig seeds (one fit per dataset x experts x seed)")
    ap.add_argument("--resume", action="store_true", help="suite: keep the fits already in --out, run the rest")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--step-times", action="store_true",
                    help="only time a few training steps of every backbone (fwd + bwd of both branches)")
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "bench_selection.json")
    args = ap.parse_args(argv)
    args.overrides = {}
    for item in args.set:
        key, sep, value = item.partition("=")
        if not sep:
            ap.error(f"--set takes KEY=JSON, got {item!r}")
        try:
            args.overrides[key] = json.loads(value)
        except json.JSONDecodeError:
            args.overrides[key] = value  # a bare string such as path_frame=chord

    import torch

    torch.set_num_threads(args.threads)
    from s2i.segmentation import segment_episode, segments_of
    from s2i.selection import SegmentSelector, SelectionConfig

    if args.step_times:
        return step_times(args)
    if args.source == "sim" and args.data and (args.seeds is not None or len(args.data) > 1):
        from suite_selection import run_suite

        return run_suite(args)
    if args.data is not None:
        if len(args.data) > 1:
            ap.error("several --data need --source sim")
        args.data = Path(args.data[0].split("=", 1)[-1])
    t0 = time.perf_counter()
    if args.source == "sim":
        if args.data is None:
            ap.error("--source sim needs --data X.hdf5 (s2i sim generate ... --expert-demos 5 -o X.hdf5)")
        experts, mixed, truth = load_sim(args.data, args.experts_data, max(args.experts))
        label = f"sim {args.data.name}"
    else:
        experts, mixed, truth = load_synthetic(args.task, args.demos, args.low_fraction, max(args.experts), args.seed)
        label = f"synthetic {args.task}-{args.demos} ({args.low_fraction:.0%} of demos with errors)"
    if len(experts) < max(args.experts):
        ap.error(f"only {len(experts)} expert demos available, asked for {max(args.experts)}")
    t_load = time.perf_counter() - t0

    t0 = time.perf_counter()
    queries, true_low = [], []
    for ep in mixed:
        b = segment_episode(ep)
        queries += segments_of(ep, b)
        true_low.append(np.asarray(truth[ep.name](b), dtype=bool))
    true_low = np.concatenate(true_low)
    expert_segs = [segments_of(ep, segment_episode(ep)) for ep in experts]
    t_segment = time.perf_counter() - t0
    print(f"data: {label}; {len(mixed)} mixed demos, {len(queries)} segments, {int(true_low.sum())} low quality; "
          f"load {t_load:.1f} s, segmentation {t_segment:.2f} s", flush=True)

    rows = []
    for backbone in args.backbones:
        for n_exp in args.experts:
            cfg = SelectionConfig(**fit_overrides(args, backbone, args.seed))
            segs = [s for demo in expert_segs[:n_exp] for s in demo]
            t0 = time.perf_counter()
            sel = SegmentSelector(cfg).fit(segs)
            t_fit = time.perf_counter() - t0
            t0 = time.perf_counter()
            scores = sel.score(queries)
            t_score = time.perf_counter() - t0
            pred_low = scores < cfg.delta_c
            m = low_quality_metrics(pred_low, true_low)
            row = {"backbone": backbone, "experts": n_exp, "expert_segments": len(segs),
                   "labeled": int(len(sel.labeled_kinds_)), **m, "fit_s": t_fit, "score_s": t_score,
                   "stages_s": dict(sel.timings_), "train_losses": [float(x) for x in sel.train_losses_]}
            rows.append(row)
            print(f"{backbone:>8} experts={n_exp} acc={m['accuracy']:.3f} P={m['precision']:.3f} R={m['recall']:.3f} "
                  f"F1={m['f1']:.3f} fit={t_fit:.1f}s score={t_score:.1f}s "
                  + " ".join(f"{k}={v:.1f}" for k, v in sel.timings_.items()), flush=True)

    header = ("| backbone | expert demos | accuracy | low precision | low recall | low F1 | augment s | render s "
              "| train s | embed labeled s | embed queries s | vote s | fit+score s |")
    lines = [header, "|" + "---|" * 13]
    for r in rows:
        st = r["stages_s"]
        lines.append(
            f"| {r['backbone']} | {r['experts']} | {r['accuracy']:.3f} | {r['precision']:.3f} | {r['recall']:.3f} "
            f"| {r['f1']:.3f} | {st['augment_s']:.1f} | {st['render_s']:.1f} | {st['train_s']:.1f} "
            f"| {st['embed_labeled_s']:.1f} | {st['embed_s']:.1f} | {st['vote_s']:.2f} | {r['fit_s'] + r['score_s']:.1f} |"
        )
    table = "\n".join(lines)
    print(table)
    result = {
        "benchmark": "bench_selection", "date": date.today().isoformat(), "command": " ".join([Path(sys.argv[0]).name, *(argv or sys.argv[1:])]),
        "machine": {"platform": platform.platform(), "cpus": os.cpu_count(), "torch_threads": args.threads,
                    "gpu": torch.cuda.is_available()},
        "data": {"label": label, "demos": len(mixed), "segments": len(queries), "low_segments": int(true_low.sum()),
                 "load_s": t_load, "segmentation_s": t_segment},
        "config": dataclasses.asdict(SelectionConfig()), "rows": rows, "table": table,
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=2, default=str))
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
