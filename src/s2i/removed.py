"""Options of the config dataclasses that earlier versions had: records (model files, annotated
datasets, config files) that still hold them read as today's configuration where they hold the
value that had them switched off (each class's ``REMOVED``)."""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from typing import Any

from s2i.errors import ConfigError


def without_removed(cls: Any, data: Mapping[str, Any], what: str) -> dict[str, Any]:
    """``data`` (a config's recorded fields) without the options ``cls.REMOVED`` lists, where they
    hold the value that switched them off; any other unknown option is an error."""
    known = {f.name for f in dataclasses.fields(cls)}
    removed = getattr(cls, "REMOVED", {})
    active = sorted(k for k in set(data) - known if k in removed and data[k] != removed[k])
    if active:
        raise ConfigError(
            f"{what} options {active} were set in a file written by an earlier s2i version, which "
            "this version no longer has; refit with this version"
        )
    unknown = sorted(set(data) - known - set(removed))
    if unknown:
        raise ConfigError(f"unknown {what} options {unknown}; the file was written by another s2i version")
    return {k: v for k, v in data.items() if k in known}
