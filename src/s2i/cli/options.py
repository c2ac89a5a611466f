"""The command line's options, in one place, shared by the commands.

A stage option is a field of a config dataclass (:class:`~s2i.segmentation.SegmentationConfig`,
:class:`~s2i.selection.SelectionConfig`, :class:`~s2i.optimization.OptimizationConfig`): its flag
is the field's name with dashes (unless the command line kept an older name), its help text is
the field's entry in the class docstring's ``Attributes:``, its default is the field's default
(the option itself defaults to None: not given). :func:`stage_values` collects what was given,
and :func:`s2i.configfile.stage_config` lays it over a ``--config`` file and the defaults.
"""

from __future__ import annotations

import dataclasses
import functools
import re
from pathlib import Path
from typing import Any, Optional

import typer
from rich.markup import escape

from s2i.configfile import stage_config
from s2i.episode import KeyMap
from s2i.errors import ConfigError
from s2i.optimization import RELABEL_MODES, OptimizationConfig
from s2i.segmentation import SegmentationConfig


@functools.cache
def field_docs(cls: type) -> dict[str, str]:
    """``{field: text}`` from the ``Attributes:`` section of ``cls``'s docstring (Google style; an
    entry may name several fields, ``a, b:`` or ``a / b:``), whitespace folded."""
    doc = cls.__doc__ or ""
    if "Attributes" not in doc:
        return {}
    body = doc.split("Attributes", 1)[1].split("\n", 1)[1]
    lines = body.splitlines()
    indents = [len(x) - len(x.lstrip()) for x in lines if x.strip()]
    base = min(indents) if indents else 0
    out: dict[str, str] = {}
    names: list[str] = []
    for line in lines:
        if not line.strip():
            continue
        indent = len(line) - len(line.lstrip())
        head = re.match(r"([A-Za-z_][\w ,/]*?):\s+(.*)", line.strip())
        if indent == base and head:
            names = [n for n in re.split(r"[,/ ]+", head.group(1)) if n]
            for n in names:
                out[n] = head.group(2)
        elif indent > base:
            for n in names:
                out[n] += " " + line.strip()
    return out


def _shown(value: Any) -> str:
    return "off" if value is None else str(value)


def config_option(cls: type, name: str, *flags: str, **kwargs: Any) -> Any:
    """A typer option for field ``name`` of ``cls``: flag ``--name-with-dashes`` unless ``flags``
    name others, default None (not given), help from the class docstring with the field's default."""
    fields = {f.name: f for f in dataclasses.fields(cls)}
    if name not in fields:
        raise ConfigError(f"{cls.__name__} has no field {name!r}")  # a programming error, named
    field = fields[name]
    if field.default is not dataclasses.MISSING:
        default = field.default
    elif field.default_factory is not dataclasses.MISSING:
        default = field.default_factory()
    else:
        raise ConfigError(f"{cls.__name__}.{name} has no default")  # a programming error, named
    text = field_docs(cls).get(name, "").replace("``", "").rstrip(".")
    help_ = escape(f"{text[:1].upper()}{text[1:]}.") if text else None  # rich would read "[paper: 64]" as markup
    return typer.Option(
        None, *(flags or ("--" + name.replace("_", "-"),)), help=help_, show_default=_shown(default), **kwargs
    )


def stage_values(**given: Any) -> dict[str, Any]:
    """The stage options given on the command line (None: not given), lists as tuples."""
    return {k: tuple(v) if isinstance(v, list) else v for k, v in given.items() if v is not None}


# --- dataset I/O, shared by every command that reads a dataset --------------------------------

FormatOpt = typer.Option(None, "--format", help="Dataset format (default: detected from the path).")
# The key options default to None (not given), so that a key the user names is known: one that
# an episode lacks is an error, where a default missing from the data only switches its use off.
_KEYS = KeyMap()
EefPosOpt = typer.Option(
    None, "--eef-pos-key", help="Observation key of the end-effector position (T, 3).", show_default=_KEYS.eef_pos
)
EefQuatOpt = typer.Option(
    None,
    "--eef-quat-key",
    help="Observation key of the end-effector quaternion (T, 4), x y z w ('' = none: position-only relabeling).",
    show_default=_KEYS.eef_quat or "",
)
GripperOpt = typer.Option(
    None,
    "--gripper-key",
    help="Observation key of the gripper joint positions ('' = none).",
    show_default=_KEYS.gripper or "",
)
ImageOpt = typer.Option(
    None, "--image-key", help="Camera observation key(s) for selection; none = state-based (empty images)."
)
DemosOpt = typer.Option(
    None,
    "--demos",
    help="Process only these demos: a filter key (mask/KEY where a demo is called KEY too) or comma-separated names.",
)
OverwriteOpt = typer.Option(
    False, "--overwrite", help="Replace an existing output that s2i wrote (never anything else, never an input)."
)
QuietOpt = typer.Option(False, "--quiet", "-q", help="No progress bars.")
EngineOpt = typer.Option(
    "local",
    "--engine",
    help="Where per-episode work runs: local, or ray (Ray tasks; needs the [ray] extra: pip install 's2i[ray]').",
)
RayAddressOpt = typer.Option(
    None, "--ray-address", help="With --engine ray: the Ray cluster to join (default: start a local one)."
)
WorkersOpt = typer.Option(
    None,
    "--workers",
    help="Worker processes over episode shards (default: the machine's cores, one per 100 demos at most; "
    "1 = this process). The output is the same for any count.",
)
ConfigFileOpt = typer.Option(
    None,
    "--config",
    help=escape(
        "A TOML file of options ([segmentation], [selection], [optimization], and for s2i "
        "run [run] and [keys]), e.g. a run folder's config.toml; options given here win over it."
    ),
)


def keys_of(
    eef_pos: Optional[str],
    eef_quat: Optional[str],
    gripper: Optional[str],
    images: Optional[list[str]] = None,
    file: Optional[dict[str, Any]] = None,
) -> KeyMap:
    """The KeyMap of the key options (None: not given), over a ``--config`` file's ``[keys]`` and
    the defaults; '' switches an optional key off.

    An optional key (quaternion, gripper) that was named explicitly is required of every episode:
    given on the command line, or in the file with another value than the default (a run folder's
    config.toml lists every key, the defaults too, and those stay as lenient as the defaults).
    """
    file = file or {}
    values: dict[str, Any] = {}
    required = []
    for name, given in (("eef_pos", eef_pos), ("eef_quat", eef_quat), ("gripper", gripper)):
        default = getattr(_KEYS, name)
        if given is not None:
            value, named = given, True
        elif file.get(name) is not None:
            value = file[name]
            named = value != default
        else:
            value, named = default, False
        values[name] = value if name == "eef_pos" else (value or None)
        if name != "eef_pos" and named and value:
            required.append(name)
    return KeyMap(**values, images=tuple(images or ()), required=tuple(required))


# --- stage options -------------------------------------------------------------------------------

MinGapOpt = config_option(SegmentationConfig, "min_gap")
VelocityOpt = config_option(SegmentationConfig, "velocity_keyframes", "--velocity-keyframes/--no-velocity-keyframes")
VelThreshOpt = config_option(SegmentationConfig, "velocity_threshold")
GripSrcOpt = config_option(SegmentationConfig, "gripper_source")
DeltaThetaOpt = config_option(OptimizationConfig, "delta_theta")
ActionTypeOpt = config_option(OptimizationConfig, "action_type")
PosScaleOpt = config_option(OptimizationConfig, "pos_scale")
RotScaleOpt = config_option(OptimizationConfig, "rot_scale")
RelabelModeOpt = config_option(OptimizationConfig, "relabel_mode")
GripperHoldOpt = config_option(OptimizationConfig, "gripper_hold")

#: The command line's relabel modes: "resequence" changes what is trained on, not the written actions.
CLI_RELABEL_MODES = tuple(m for m in RELABEL_MODES if m != "resequence")


def segmentation_config(
    file: dict[str, dict[str, Any]],
    min_gap: Optional[int],
    velocity: Optional[bool],
    velocity_threshold: Optional[float],
    gripper_source: Optional[str],
) -> SegmentationConfig:
    """The segmentation options given (None: not given) over a ``--config`` file's table."""
    given = stage_values(
        min_gap=min_gap,
        velocity_keyframes=velocity,
        velocity_threshold=velocity_threshold,
        gripper_source=gripper_source,
    )
    return stage_config(SegmentationConfig, file.get("segmentation"), given, "segmentation")


def optimization_config(
    file: dict[str, dict[str, Any]],
    delta_theta: Optional[float],
    action_type: Optional[str],
    pos_scale: Optional[float],
    rot_scale: Optional[float],
    mode: Optional[str],
    gripper_hold: Optional[float],
) -> OptimizationConfig:
    """The optimization options given (None: not given) over a ``--config`` file's table."""
    given = stage_values(
        delta_theta=delta_theta,
        action_type=action_type,
        pos_scale=pos_scale,
        rot_scale=rot_scale,
        relabel_mode=relabel_mode(mode),
        gripper_hold=gripper_hold,
    )
    return stage_config(OptimizationConfig, file.get("optimization"), given, "optimization")


def relabel_mode(mode: Optional[str]) -> Optional[str]:
    """``mode`` if the command line can write it (None: not given)."""
    if mode is not None and mode not in CLI_RELABEL_MODES:
        names = f"{', '.join(CLI_RELABEL_MODES[:-1])} or {CLI_RELABEL_MODES[-1]}"
        raise ConfigError(
            f"--relabel-mode must be {names}, got {mode!r}; to train on tau' alone, "
            "keep the steps whose s2i_kept is true"
        )
    return mode


def read_stage_file(path: Optional[Path]) -> dict[str, dict[str, Any]]:
    """The tables of a ``--config`` file, or none."""
    if path is None:
        return {}
    from s2i.configfile import read_config

    return read_config(path)
