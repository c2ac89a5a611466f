"""Run configurations as TOML files: what ``--config FILE`` reads and every run folder's ``config.toml``.

A file has up to four tables, each optional; a missing key keeps its default::

    [run]           # s2i run's inputs: mixed, out, expert, expert_demos, labels, format, demos, optimize
    [keys]          # the dataset's key specs: eef_pos, eef_quat, gripper, images
    [segmentation]  # fields of SegmentationConfig
    [selection]     # fields of SelectionConfig
    [optimization]  # fields of OptimizationConfig

Options given on the command line win over the file, the file over the defaults. A key that no
table knows is an error naming the file, so a typo never goes unnoticed. TOML has no null: a
field whose value is None is left out, which is its default wherever one is None.
"""

from __future__ import annotations

import dataclasses
import sys
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from s2i.errors import ConfigError
from s2i.removed import without_removed

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - Python 3.10
    import tomli as tomllib

#: Keys of the ``[run]`` table (``s2i run``'s inputs and the segments it optimizes).
RUN_KEYS = ("mixed", "out", "expert", "expert_demos", "labels", "format", "demos", "optimize")
#: Keys of the ``[keys]`` table (:class:`s2i.episode.KeyMap`).
KEY_KEYS = ("eef_pos", "eef_quat", "gripper", "images")
#: The stage tables, in the order a file lists them.
STAGES = ("segmentation", "selection", "optimization")


def _stage_class(name: str) -> type:
    if name == "segmentation":
        from s2i.segmentation import SegmentationConfig

        return SegmentationConfig
    if name == "optimization":
        from s2i.optimization import OptimizationConfig

        return OptimizationConfig
    from s2i.selection.config import SelectionConfig  # torch: only where a file has the table

    return SelectionConfig


def _tuples(value: Any) -> Any:
    """TOML arrays as tuples, the config dataclasses' containers."""
    return tuple(_tuples(v) for v in value) if isinstance(value, list) else value


def read_config(path: Path | str) -> dict[str, dict[str, Any]]:
    """The tables of a configuration file, checked: ``{"run": {...}, "keys": {...}, "segmentation": {...}, ...}``.

    Raises:
        ConfigError: the file is missing or not TOML, or holds a table or key s2i does not know.
    """
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise ConfigError(f"configuration file {path} does not exist") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"cannot read configuration file {path}: {exc}") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path} is not valid TOML: {exc}") from None
    known = {"run": RUN_KEYS, "keys": KEY_KEYS}
    out: dict[str, dict[str, Any]] = {}
    for table, values in data.items():
        if table not in (*known, *STAGES):
            raise ConfigError(f"{path}: unknown table [{table}]; the tables are {', '.join((*known, *STAGES))}")
        if not isinstance(values, dict):
            raise ConfigError(f"{path}: {table} must be a table ([{table}]), got a {type(values).__name__}")
        names = known.get(table) or tuple(f.name for f in dataclasses.fields(_stage_class(table)))
        removed = getattr(_stage_class(table), "REMOVED", {}) if table in STAGES else {}
        unknown = sorted(set(values) - set(names) - set(removed))
        if unknown:
            raise ConfigError(
                f"{path}: unknown key(s) {', '.join(unknown)} in [{table}]; see `s2i run --help` "
                "or the fields of the stage's config class"
            )
        out[table] = {k: _tuples(v) for k, v in values.items()}
    return out


def stage_config(cls: type, file_values: Mapping[str, Any] | None, cli_values: Mapping[str, Any], what: str) -> Any:
    """``cls`` from its defaults, then a file's table, then the options given on the command line
    (None = not given)."""
    values = without_removed(cls, dict(file_values or {}), what)
    values.update({k: v for k, v in cli_values.items() if v is not None})
    return cls(**values)


def _plain(value: Any) -> Any:
    """``value`` as TOML can hold it: tuples as arrays, paths as strings, None left out (by the caller)."""
    if isinstance(value, (tuple, list)):
        return [_plain(v) for v in value]
    if isinstance(value, Path):
        return str(value)
    return value


def config_text(run: Mapping[str, Any], keys: Mapping[str, Any], stages: Mapping[str, Any]) -> str:
    """The TOML of a run: ``run`` and ``keys`` as tables of plain values, ``stages`` as
    ``{name: config dataclass or None}``. Values that are None are left out."""
    import tomli_w

    doc: dict[str, dict[str, Any]] = {}
    for table, values in (("run", run), ("keys", keys)):
        doc[table] = {k: _plain(v) for k, v in values.items() if v is not None}
    for name in STAGES:
        cfg = stages.get(name)
        if cfg is not None:
            doc[name] = {
                f.name: _plain(getattr(cfg, f.name))
                for f in dataclasses.fields(cfg)
                if getattr(cfg, f.name) is not None
            }
    head = "# The configuration of this run. To run it again: s2i run --config THIS_FILE -o NEW_OUTPUT\n\n"
    return head + tomli_w.dumps(doc)


__all__ = ["KEY_KEYS", "RUN_KEYS", "STAGES", "config_text", "read_config", "stage_config"]
