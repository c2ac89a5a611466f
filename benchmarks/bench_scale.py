"""Datasets bigger than one process: wall time and peak memory of ``s2i optimize`` and
``s2i run`` against the number of demos and of worker processes.

For each size (default 1k, 4k and 16k demos) it writes a synthetic dataset in robomimic HDF5 and
LeRobot v3.0 (:func:`s2i_eval.testing.datasets.synthetic_episodes`, 80-120 steps per demo, generated
lazily so the generator holds one demo at a time), then runs each command as its own process with
``--workers 1`` and ``--workers 2`` and samples, every 20 ms, the resident memory of the command
and of its workers (psutil). ``run`` reuses one segment model (``--checkpoint``, trained by the
first run) so its time is the per-episode work, not the fit. ``--engines local ray`` adds the same
runs as Ray tasks on a local Ray cluster started by the command (``--engine ray``, as many CPUs as
workers; its raylet and workers are counted as the command's children). Also checks that every
worker count and engine wrote the same bytes.

Goals: peak memory flat (16x demos < 1.3x memory), time linear in demos, 2 workers at
least 1.6x faster than 1 (which needs 2 idle cores).

Usage: python benchmarks/bench_scale.py [--sizes 1000 4000 16000] [--formats robomimic lerobot]
       [--commands optimize run] [--workers 1 2] [--engines local ray] [--image-size 32] [--work DIR]
       [--out benchmarks/results/bench_scale.json]
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import platform
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from datetime import date
from pathlib import Path
from typing import Sequence

import numpy as np
import psutil

from s2i_eval.testing import datasets as synthetic

RESULTS = Path(__file__).parent / "results"
FAST_RUN = ["--num-positive", "16", "--num-negative", "16", "--epochs", "2", "--backbone", "small", "--no-report"]
LEROBOT_KEYS = ["--eef-pos-key", "observation.state[0:3]", "--eef-quat-key", "observation.state[3:7]",
                "--gripper-key", "observation.state[7:9]"]


class LazyEpisodes(Sequence):
    """``n`` seeded synthetic demos, made on access: demo i is the same whenever it is asked for."""

    def __init__(self, n: int, seed: int) -> None:
        self.n, self.seed = n, seed

    def __len__(self) -> int:
        return self.n

    def __getitem__(self, i):
        if isinstance(i, slice):
            return [self[j] for j in range(*i.indices(self.n))]
        if not 0 <= i < self.n:
            raise IndexError(i)
        return synthetic.synthetic_episodes([self.length(i)], seed=self.seed * 1_000_003 + i)[0]

    def length(self, i: int) -> int:
        return int(np.random.default_rng((self.seed, i)).integers(80, 121))

    def steps(self) -> int:
        return sum(self.length(i) for i in range(self.n))


def make_dataset(fmt: str, n: int, folder: Path, seed: int = 0, meta_row_group: int | None = None) -> Path:
    suffix = "" if meta_row_group is None else f"_meta{meta_row_group}"
    path = folder / (f"mixed_{n}.hdf5" if fmt == "robomimic" else f"mixed_{n}_lerobot{suffix}")
    if not path.exists():
        if fmt == "robomimic":
            synthetic.write_robomimic(path, LazyEpisodes(n, seed))
        else:  # LeRobot's own layout: many episodes per data file
            synthetic.write_lerobot(path, LazyEpisodes(n, seed), episodes_per_file=500, row_group_rows=1000,
                                    meta_row_group_rows=meta_row_group)
    return path


def digest(path: Path) -> str:
    h = hashlib.sha256()
    files = [path] if path.is_file() else sorted(p for p in path.rglob("*") if p.is_file())
    for f in files:
        h.update(str(f.relative_to(path) if f != path else "").encode())
        with f.open("rb") as src:
            for block in iter(lambda: src.read(1 << 20), b""):
                h.update(block)
    return h.hexdigest()


def measure(cmd: list[str], env: dict) -> dict:
    """Run ``cmd``; wall seconds, CPU seconds (user + system, the command and its workers) and
    peak RSS (MB) of the command alone and with its workers. CPU seconds barely depend on other
    load on the machine, wall seconds do."""
    cpu0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    proc = psutil.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    peak_main = peak_total = 0
    while proc.poll() is None:
        try:
            main = proc.memory_info().rss
            kids = sum(c.memory_info().rss for c in proc.children(recursive=True))
        except psutil.Error:
            continue
        peak_main, peak_total = max(peak_main, main), max(peak_total, main + kids)
        time.sleep(0.02)
    wall = time.perf_counter() - t0
    out, err = proc.communicate()
    if proc.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} failed ({proc.returncode}): {err.strip()[-2000:]}")
    cpu1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (cpu1.ru_utime - cpu0.ru_utime) + (cpu1.ru_stime - cpu0.ru_stime)
    return {"wall_s": round(wall, 2), "cpu_s": round(cpu, 2), "rss_main_mb": round(peak_main / 2**20, 1),
            "rss_total_mb": round(peak_total / 2**20, 1)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[1000, 4000, 16000])
    ap.add_argument("--formats", nargs="+", default=["robomimic", "lerobot"], choices=["robomimic", "lerobot"])
    ap.add_argument("--commands", nargs="+", default=["optimize", "run"], choices=["optimize", "run"])
    ap.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--engines", nargs="+", default=["local"], choices=["local", "ray"])
    ap.add_argument("--lerobot-meta-row-group", type=int, default=None,
                    help="rows per row group of the LeRobot input's meta/episodes (default: one group, as "
                         "pandas writes it; LeRobot's recorder writes 10). Parquet decodes a whole group, so "
                         "the reader holds the largest one")
    ap.add_argument("--work", type=Path, default=None, help="where datasets go (default: a temporary folder)")
    ap.add_argument("--out", type=Path, default=RESULTS / "bench_scale.json")
    ap.add_argument("--image-size", type=int, default=32,
                    help="segment image side for run (the default selector's is 64; 32 keeps the benchmark short)")
    args = ap.parse_args()

    work = args.work or Path(tempfile.mkdtemp(prefix="s2i_bench_scale_"))
    work.mkdir(parents=True, exist_ok=True)
    env = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONPATH": os.pathsep.join(sys.path)}
    s2i = [sys.executable, "-c", "from s2i.cli.main import app; app()"]
    rows = []
    try:
        for fmt in args.formats:
            keys = LEROBOT_KEYS if fmt == "lerobot" else []
            expert = make_dataset(fmt, 3, work, seed=99)
            model = work / f"model_{fmt}{'' if args.image_size == 32 else f'_{args.image_size}px'}.pt"
            for n in args.sizes:
                data = make_dataset(fmt, n, work, meta_row_group=args.lerobot_meta_row_group)
                steps = LazyEpisodes(n, 0).steps()  # make_dataset's seed
                for command in args.commands:
                    digests = set()
                    for engine, w in [(e, w) for e in args.engines for w in args.workers]:
                        out = work / (f"out_{fmt}_{n}_{command}_{engine}_{w}" + (".hdf5" if fmt == "robomimic" else ""))
                        cmd = [*s2i, command, str(data), "-o", str(out), "--workers", str(w), "--engine", engine,
                               "-q", "--overwrite", *keys]
                        if command == "run":
                            cmd += ["--expert", str(expert), "--checkpoint", str(model), *FAST_RUN, "--image-size", str(args.image_size)]
                        row = {"format": fmt, "demos": n, "steps": steps, "command": command, "engine": engine,
                               "workers": w,
                               **({"image_size": args.image_size} if command == "run" else {}), **measure(cmd, env)}
                        row["cpu_us_per_step"] = round(row["cpu_s"] / row["steps"] * 1e6, 1)
                        digests.add(digest(out))
                        rows.append(row)
                        print(json.dumps(row), flush=True)
                        shutil.rmtree(out) if out.is_dir() else out.unlink()
                        run_dir = out.parent / f"{out.stem}_s2i"
                        if run_dir.exists():
                            shutil.rmtree(run_dir)
                    rows[-1]["same_bytes_for_all_workers"] = len(digests) == 1
    finally:
        if args.work is None:
            shutil.rmtree(work, ignore_errors=True)

    goals = _goals(rows, args)
    print(_table(rows))
    for g in goals:
        print(g["what"], "->", g["value"], "(goal met)" if g["met"] else "(goal NOT met)")
    result = {
        "benchmark": "bench_scale", "date": str(date.today()),
        "machine": f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores "
                   f"({len(os.sched_getaffinity(0))} usable), load average {os.getloadavg()[0]:.1f} at the end",
        "command": " ".join(["python", "benchmarks/bench_scale.py", *sys.argv[1:]]),
        "rows": rows, "goals": goals,
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=1))
    print(f"wrote {args.out}")


def _goals(rows: list[dict], args) -> list[dict]:
    out = []
    lo, hi = min(args.sizes), max(args.sizes)
    if lo == hi:
        return out
    for fmt in args.formats:
        for command in args.commands:
            def cell(n, w, key, engine=args.engines[0]):
                return next(r[key] for r in rows if (r["format"], r["command"], r["demos"], r["workers"],
                                                     r.get("engine", "local")) == (fmt, command, n, w, engine))
            w1 = min(args.workers)
            mem = cell(hi, w1, "rss_main_mb") / cell(lo, w1, "rss_main_mb")
            out.append({"what": f"{fmt} {command}: peak RSS {hi} / {lo} demos, {w1} worker",
                        "value": round(mem, 2), "met": mem < 1.3})
            per = [cell(n, w1, "wall_s") / n * 1000 for n in (lo, hi)]
            out.append({"what": f"{fmt} {command}: s per 1k demos at {lo} and {hi} (linear: equal)",
                        "value": [round(p, 2) for p in per], "met": per[1] <= 1.2 * per[0]})
            if 2 in args.workers and w1 == 1:
                speedup = cell(hi, 1, "wall_s") / cell(hi, 2, "wall_s")
                out.append({"what": f"{fmt} {command}: speed-up of 2 workers at {hi} demos",
                            "value": round(speedup, 2), "met": speedup >= 1.6})
                if "ray" in args.engines:
                    speedup = cell(hi, 1, "wall_s") / cell(hi, 2, "wall_s", "ray")
                    out.append({"what": f"{fmt} {command}: speed-up of a 2-CPU local Ray cluster at {hi} demos",
                                "value": round(speedup, 2), "met": speedup >= 1.6})
    return out


def _table(rows: list[dict]) -> str:
    head = ("| format | demos | steps | command | engine | workers | wall s | CPU s | CPU µs per step | "
            "peak RSS MB (main) | peak RSS MB (with workers) |")
    lines = [head, "|" + "---|" * 11]
    for r in rows:
        lines.append(f"| {r['format']} | {r['demos']} | {r.get('steps', '-')} | {r['command']} | "
                     f"{r.get('engine', 'local')} | {r['workers']} | {r['wall_s']} | "
                     f"{r.get('cpu_s', '-')} | {r.get('cpu_us_per_step', '-')} | "
                     f"{r['rss_main_mb']} | {r['rss_total_mb']} |")
    return "\n".join(lines)


if __name__ == "__main__":
    main()
