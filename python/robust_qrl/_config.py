"""How ``make``'s arguments become a ``qrl`` configuration: a source and ``--set`` overrides."""

from __future__ import annotations

import json
import math
import os
import warnings
from collections.abc import Iterable, Mapping
from typing import Any

import numpy as np

# Keyword arguments that are not fields of ``[env]``: the ``[device]`` section, as the
# ``--device`` and ``--device-timeout`` flags of ``qrl`` set it.
_SPECIAL_KEYS = {"device": "device.command", "device_timeout": "device.timeout_s"}


def resolve_source(source: str | os.PathLike[str]) -> tuple[str, bool]:
    """``(text, is_file)``: a path-like, a name ending in ``.toml`` or a name with a path
    separator is a configuration file; anything else is a shipped preset's name."""
    if isinstance(source, os.PathLike):
        return os.fspath(source), True
    if not isinstance(source, str):
        raise TypeError(f"source must be a preset name or a path, not {type(source).__name__}")
    is_file = source.endswith(".toml") or "/" in source or os.sep in source
    return source, is_file


def toml_value(value: Any) -> str:
    """A Python value as the TOML literal ``qrl --set`` would parse back to the same value.

    Strings are always quoted, so ``observables="X, Y, Z"`` reaches the configuration as
    that string; floats are written with ``repr``, which round-trips exactly.
    """
    if isinstance(value, (bool, np.bool_)):
        return "true" if value else "false"
    if isinstance(value, (int, np.integer)):
        return str(int(value))
    if isinstance(value, (float, np.floating)):
        v = float(value)
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(value, str):
        # A JSON string is a valid TOML basic string (the same escapes).
        return json.dumps(value)
    if isinstance(value, np.ndarray):
        value = value.tolist()
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(toml_value(v) for v in value) + "]"
    raise TypeError(
        f"cannot pass a {type(value).__name__} as a configuration value "
        "(use a bool, int, float, str or a list of them)"
    )


def build_overrides(
    overrides: Iterable[str] | str | None, settings: Mapping[str, Any]
) -> list[str]:
    """The ``key=value`` overrides of ``make``: ``overrides`` as given (``qrl --set``
    syntax), then one per keyword argument.

    A bare key is a field of ``[env]`` (``delta=0.1`` is ``env.delta=0.1``); a dotted key
    is used as it is (``**{"agent.hidden": 32}``); ``device`` and ``device_timeout`` set
    ``device.command`` and ``device.timeout_s``. A value of ``None`` is skipped.
    """
    if isinstance(overrides, str):
        out = [overrides]
    else:
        out = list(overrides or [])
    for item in out:
        if not isinstance(item, str):
            raise TypeError(f"overrides must be 'key=value' strings, got {item!r}")
    for key, value in settings.items():
        if value is None:
            continue
        if key in _SPECIAL_KEYS:
            full = _SPECIAL_KEYS[key]
        elif "." in key:
            full = key
        else:
            full = f"env.{key}"
        out.append(f"{full}={toml_value(value)}")
    return out


def _deprecated_alias(settings: dict[str, Any], old: str, new: str, value: Any) -> Any:
    """Pops the deprecated keyword ``old`` from ``settings``: its value, with a
    ``DeprecationWarning`` naming ``new``, unless ``new`` was given too (an error)."""
    if old not in settings:
        return value
    old_value = settings.pop(old)
    if value is not None:
        raise TypeError(f"`{old}` is the deprecated name of `{new}`: give `{new}` only")
    warnings.warn(f"`{old}` is deprecated: use `{new}`", DeprecationWarning, stacklevel=3)
    return old_value
