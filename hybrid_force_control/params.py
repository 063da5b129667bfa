"""Parameter declarations shared by the core, the YAML loader and the ROS nodes.

Each configuration dataclass of the core declares its fields with `param(...)`: a default, a
description with units and the source of the value, and bounds or choices. The ROS nodes
turn the same metadata into ParameterDescriptors, and the offline engine validates a YAML
file against it, so there is one place where a parameter is defined.
"""
from __future__ import annotations

import dataclasses
import math
import os
import tempfile
from pathlib import Path
from typing import Any, Mapping, TypeVar

T = TypeVar("T")


class ConfigError(ValueError):
    """A configuration value or key that the stack refuses, with the reason."""


def output_dir(path: str | os.PathLike[str], what: str) -> Path:
    """Directory `path` for a command's output (`what`, e.g. "the sweep's results"), created with
    its parents and checked writable before any work; ConfigError saying why not. Permission bits
    do not tell (root, read-only mounts, /proc), so a directory is made in it and removed."""
    path = Path(path)
    try:
        path.mkdir(parents=True, exist_ok=True)
        os.rmdir(tempfile.mkdtemp(prefix=".hfc_", dir=path))
    except OSError as exc:
        raise ConfigError(f"cannot write {what} in {path}: {exc.strerror}") from None
    return path


def param(
    default: Any,
    description: str,
    low: float | None = None,
    high: float | None = None,
    choices: tuple[str, ...] = (),
    read_only: bool = False,
) -> Any:
    """A dataclass field with the metadata that a ParameterDescriptor needs."""
    return dataclasses.field(
        default=default,
        metadata={"description": description, "low": low, "high": high, "choices": choices, "read_only": read_only},
    )


def kind(default: Any) -> str:
    """The parameter type of a default: bool, int, float, str, float_array or str_array.

    An empty tuple is a string array of any length (e.g. a topic list); a non-empty array
    default also fixes the array's length.
    """
    if isinstance(default, bool):
        return "bool"
    if isinstance(default, int):
        return "int"
    if isinstance(default, float):
        return "float"
    if isinstance(default, str):
        return "str"
    if default == ():
        return "str_array"
    if isinstance(default, tuple) and all(isinstance(v, float) for v in default):
        return "float_array"
    if isinstance(default, tuple) and all(isinstance(v, str) for v in default):
        return "str_array"
    raise TypeError(f"unsupported parameter default {default!r}")


def check_value(field: dataclasses.Field, value: Any) -> Any:
    """Return value converted to the field's type, or raise ConfigError saying why not.

    Types are as strict as rclpy's: an integer is not accepted for a float parameter (write
    5.0, not 5), so that a file that loads offline also loads in a node.
    """
    name, meta, k = field.name, field.metadata, kind(field.default)
    if k == "float":
        if isinstance(value, bool) or not isinstance(value, float):
            hint = f" (write {value}.0, not {value})" if isinstance(value, int) and not isinstance(value, bool) else ""
            raise ConfigError(f"{name}: expected a float, got {value!r}{hint}")
        values = (value,)
    elif k == "float_array":
        if not isinstance(value, (list, tuple)) or not all(isinstance(v, float) and not isinstance(v, bool) for v in value):
            raise ConfigError(f"{name}: expected a list of floats, got {value!r}")
        if len(value) != len(field.default):
            raise ConfigError(f"{name}: expected {len(field.default)} values, got {len(value)}")
        value = tuple(value)
        values = value
    elif k == "int":
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{name}: expected an integer, got {value!r}")
        values = (value,)
    elif k == "bool":
        if not isinstance(value, bool):
            raise ConfigError(f"{name}: expected true or false, got {value!r}")
        return value
    elif k == "str":
        if not isinstance(value, str):
            raise ConfigError(f"{name}: expected a string, got {value!r}")
        if meta["choices"] and value not in meta["choices"]:
            raise ConfigError(f"{name}: {value!r} is not one of {', '.join(meta['choices'])}")
        return value
    else:
        if not isinstance(value, (list, tuple)) or not all(isinstance(v, str) for v in value):
            raise ConfigError(f"{name}: expected a list of strings, got {value!r}")
        if field.default and len(value) != len(field.default):
            raise ConfigError(f"{name}: expected {len(field.default)} names, got {len(value)}")
        return tuple(value)
    for v in values:
        if not math.isfinite(v):
            raise ConfigError(f"{name}: {v!r} is not finite")
        if meta["low"] is not None and v < meta["low"]:
            raise ConfigError(f"{name}: {v!r} is below the minimum {meta['low']!r}")
        if meta["high"] is not None and v > meta["high"]:
            raise ConfigError(f"{name}: {v!r} is above the maximum {meta['high']!r}")
    return value


def build(cls: type[T], values: Mapping[str, Any], allowed_extra: frozenset[str] = frozenset()) -> T:
    """Build dataclass cls from values, checking each one; unknown keys are errors.

    Keys in allowed_extra are accepted and ignored (parameters that another part of the
    same node owns). The dataclass's own __post_init__ checks relations between fields.
    """
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(values) - set(fields) - allowed_extra)
    if unknown:
        raise ConfigError(f"unknown parameter(s) for {cls.__name__}: {', '.join(unknown)}")
    kwargs = {n: check_value(fields[n], v) for n, v in values.items() if n in fields}
    try:
        return cls(**kwargs)
    except ConfigError:
        raise
    except ValueError as exc:
        raise ConfigError(str(exc)) from exc


def field_names(cls: type) -> frozenset[str]:
    """Names of the parameters that dataclass cls declares."""
    return frozenset(f.name for f in dataclasses.fields(cls))
