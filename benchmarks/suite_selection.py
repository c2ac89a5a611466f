"""Suite mode of ``bench_selection.py``: several sim datasets x expert counts x seeds, per level.

Kept beside ``bench_selection.py`` (which dispatches here) so that its single-run mode stays as it was.
Per fit: low-quality precision / recall / F1 over all segments; per level (``better``, ``okay``,
``worse``) F1 and the false-alarm rate fp / (fp + tn), the share of truly-clean segments labeled
low. Aggregates: mean, std (population), min and max over the seeds.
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
from typing import Sequence

import numpy as np

from s2i_eval.selection import load_segments, low_quality_metrics
from s2i_eval.sim import LEVELS


def camera_calibration(path: Path, keys: Sequence[str]) -> dict:
    """``SelectionConfig.camera_calibration`` from a ``s2i sim generate --images`` file: each
    camera's recorded intrinsics and its world-to-camera transform (fixed cameras only)."""
    import h5py

    out = {}
    with h5py.File(path, "r") as f:
        for key in keys:
            cam = key.removesuffix("_image")
            if f"cameras/{cam}" not in f:
                raise SystemExit(f"error: {path} has no cameras/{cam} (generate it with --images)")
            ext = f[f"data/{next(iter(f['data']))}/camera_extrinsics/{cam}"][()]
            if not np.allclose(ext, ext[0], atol=1e-6):
                raise SystemExit(f"error: camera {cam} moves during a demo; only fixed cameras have one calibration")
            out[key] = {"K": f[f"cameras/{cam}"].attrs["intrinsics"].tolist(), "world_to_camera": ext[0].tolist()}
    return out


def fit_overrides(args: argparse.Namespace, backbone: str, seed: int) -> dict:
    """``SelectionConfig`` fields of one fit: ``--set`` overrides, then the fit's backbone and seed,
    then ``--epochs`` and ``--image-size`` where given (single-run and suite mode alike)."""
    overrides = {**getattr(args, "overrides", {}), "backbone": backbone, "seed": seed}
    if args.epochs is not None:
        overrides["epochs"] = args.epochs
    if args.image_size is not None:
        overrides["image_size"] = args.image_size
    return overrides


def _cell(pred: np.ndarray, info: dict[str, np.ndarray]) -> dict:
    out = {**low_quality_metrics(pred, info["true"]), "f1_min5": low_quality_metrics(pred, info["true_min5"])["f1"],
           "levels": {}}
    for lv in LEVELS:
        m = info["level"] == lv
        if m.any():
            out["levels"][lv] = {**low_quality_metrics(pred[m], info["true"][m]), "segments": int(m.sum()),
                                 "low": int(info["true"][m].sum())}
    return out


def _agg(values: list[float]) -> dict[str, float]:
    a = np.asarray(values, dtype=float)
    return {"mean": float(a.mean()), "std": float(a.std()), "min": float(a.min()), "max": float(a.max()), "n": int(a.size)}


def _summaries(rows: list[dict]) -> list[dict]:
    out = []
    keys = sorted({(r["data"], r["experts"], r["backbone"]) for r in rows}, key=lambda k: (k[0], k[2], k[1]))
    for data, n_exp, bb in keys:
        cell = [r for r in rows if (r["data"], r["experts"], r["backbone"]) == (data, n_exp, bb)]
        s = {"data": data, "experts": n_exp, "backbone": bb, "seeds": [r["seed"] for r in cell]}
        for k in ("f1", "precision", "recall", "f1_min5", "fit_s"):
            s[k] = _agg([r[k] for r in cell])
        for lv in LEVELS:
            if all(lv in r["levels"] for r in cell):
                s[f"false_alarm_{lv}"] = _agg([r["levels"][lv]["false_alarm"] for r in cell])
                s[f"f1_{lv}"] = _agg([r["levels"][lv]["f1"] for r in cell])
        out.append(s)
    return out


def _fmt(a: dict | None, digits: int = 3) -> str:
    if a is None:
        return "-"
    if a["n"] == 1:
        return f"{a['mean']:.{digits}f}"
    return f"{a['mean']:.{digits}f} ± {a['std']:.{digits}f} ({a['min']:.{digits}f}-{a['max']:.{digits}f})"


def _table(summ: list[dict]) -> str:
    lines = ["| data | expert demos | seeds | low F1 | low precision | low recall | false alarms better "
             "| false alarms okay | false alarms worse | F1 okay | F1 worse | F1 (>= max(5, 20 %)) | fit+score s |",
             "|" + "---|" * 13]
    for s in summ:
        lines.append(
            f"| {s['data']} | {s['experts']} | {len(s['seeds'])} | {_fmt(s['f1'])} | {_fmt(s['precision'])} "
            f"| {_fmt(s['recall'])} | {_fmt(s.get('false_alarm_better'))} | {_fmt(s.get('false_alarm_okay'))} "
            f"| {_fmt(s.get('false_alarm_worse'))} | {_fmt(s.get('f1_okay'))} | {_fmt(s.get('f1_worse'))} "
            f"| {_fmt(s['f1_min5'])} | {s['fit_s']['mean']:.0f} |")
    return "\n".join(lines)


def run_suite(args: argparse.Namespace) -> int:
    from s2i.selection import SegmentSelector, SelectionConfig

    t_start = time.perf_counter()
    seeds = args.seeds if args.seeds is not None else [args.seed]
    specs = []
    for item in args.data:
        label, _, path = item.rpartition("=")
        specs.append((label or Path(path).stem, Path(path)))
    data, meta = {}, {}
    specs_path = dict(specs)
    for label, path in specs:
        t0 = time.perf_counter()
        data[label] = load_segments(label, path, max(args.experts), args.image_keys)
        info = data[label][2]
        meta[label] = {"path": str(path), "segments": int(info["true"].size), "low_segments": int(info["true"].sum()),
                       "low_segments_min5": int(info["true_min5"].sum()),
                       "per_level": {lv: {"segments": int((info["level"] == lv).sum()),
                                          "low": int(info["true"][info["level"] == lv].sum())} for lv in LEVELS},
                       "load_and_segment_s": time.perf_counter() - t0}
        print(f"data {label}: {path}; {meta[label]['segments']} segments, {meta[label]['low_segments']} low "
              f"({meta[label]['per_level']})", flush=True)
    rows: list[dict] = []
    result = {"benchmark": "bench_selection --seeds (suite)", "date": date.today().isoformat(),
              "command": " ".join([Path(sys.argv[0]).name, *sys.argv[1:]]),
              "machine": {"platform": platform.platform(), "cpus": os.cpu_count(), "torch_threads": args.threads},
              "data": meta, "config": dataclasses.asdict(SelectionConfig(**getattr(args, "overrides", {}))),
              "overrides": getattr(args, "overrides", {}), "rows": rows}

    def write() -> None:
        result["summary"] = _summaries(rows)
        result["table"] = _table(result["summary"])
        result["wall_s"] = time.perf_counter() - t_start
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(result, indent=2, default=str))

    if getattr(args, "resume", False) and args.out.is_file():
        # Keep the fits a killed run already made (same data labels, experts, seed, backbone).
        rows += [r for r in json.loads(args.out.read_text()).get("rows", []) if r["data"] in data]
        print(f"resuming: {len(rows)} fits from {args.out}", flush=True)
    done = {(r["data"], r["experts"], r["backbone"], r["seed"]) for r in rows}
    # Seeds outside datasets: a run stopped early still has every dataset at the first seeds.
    for backbone in args.backbones:
        for n_exp in args.experts:
            for seed in seeds:
                for label, _ in specs:
                    if (label, n_exp, backbone, seed) in done:
                        continue
                    expert_segs, queries, info = data[label]
                    segs = [s for demo in expert_segs[:n_exp] for s in demo]
                    overrides = fit_overrides(args, backbone, seed)
                    if args.image_keys:
                        overrides.update(image_keys=tuple(args.image_keys),
                                         camera_calibration=camera_calibration(specs_path[label], args.image_keys))
                    cfg = SelectionConfig(**overrides)
                    t0 = time.perf_counter()
                    sel = SegmentSelector(cfg).fit(segs)
                    scores = np.asarray(sel.score(queries))
                    t_fit = time.perf_counter() - t0
                    pred = scores < cfg.delta_c
                    row = {"data": label, "experts": n_exp, "backbone": backbone, "seed": seed, "fit_s": t_fit,
                           **_cell(pred, info), "pred_low": pred.tolist(), "scores": scores.tolist()}
                    rows.append(row)
                    write()
                    lv = row["levels"]
                    print(f"{label} experts={n_exp} seed={seed}: F1={row['f1']:.3f} P={row['precision']:.3f} "
                          f"R={row['recall']:.3f} FA better={lv.get('better', {}).get('false_alarm', float('nan')):.3f} "
                          f"fit+score={t_fit:.0f}s", flush=True)
    write()
    print(result["table"])
    print(f"wrote {args.out} (wall {result['wall_s']:.0f} s)")
    return 0
