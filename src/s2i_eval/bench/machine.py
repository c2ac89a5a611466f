"""What a benchmark cell ran on."""

from __future__ import annotations

from pathlib import Path


def machine() -> dict:
    """What a cell ran on: CPU model and family, and the versions of what trains and simulates.
    Floating point differs between CPU families (training, the selector's fit), so two machines
    give two draws of the same seed: the record says which draw a cell is."""
    import platform

    import numpy
    import torch

    cpu: dict[str, str] = {}
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            key, _, value = line.partition(":")
            key = key.strip()
            if key in ("model name", "cpu family", "model") and key not in cpu:
                cpu[key] = value.strip()
    except OSError:
        pass
    try:
        import mujoco

        mujoco_version = mujoco.__version__
    except ImportError:
        mujoco_version = ""
    return {
        "cpu": cpu.get("model name", platform.processor()), "cpu_family": cpu.get("cpu family", ""),
        "cpu_model": cpu.get("model", ""), "torch": torch.__version__, "mujoco": mujoco_version,
        "numpy": numpy.__version__,
    }
