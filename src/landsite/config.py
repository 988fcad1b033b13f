"""The one configuration schema of landsite (pydantic).

Every parameter is declared once, here, with its unit, default, allowed range and a one-line
description. A TOML file is overlaid on the defaults; an unknown key or an out-of-range value raises
:class:`~landsite.errors.ConfigError` naming the key, the value and the allowed range.

Sections are added by the modules that need them, but always in this file: no other module invents
its own configuration format. ``landsite config --show`` prints the effective configuration.

>>> cfg = load_config(overrides={"camera": {"hfov_deg": 60.0}})
>>> cfg.camera.hfov_deg
60.0
>>> try:
...     load_config(overrides={"camera": {"hfov_deg": 200.0}})
... except ConfigError as exc:
...     print(str(exc)[:61])
camera.hfov_deg = 200.0 is out of range: allowed (0, 180) deg
"""

from __future__ import annotations

import math
import tomllib
from pathlib import Path
from typing import Any

import annotated_types as at
from pydantic import BaseModel, ConfigDict, Field, ValidationError

from landsite.errors import ConfigError


def param(default: Any, unit: str, description: str, *, ge: float | None = None,
          gt: float | None = None, le: float | None = None, lt: float | None = None) -> Any:
    """Declare one parameter: default, unit ('' if none), one-line description and range."""
    return Field(default, ge=ge, gt=gt, le=le, lt=lt, description=description,
                 json_schema_extra={"unit": unit})


class Section(BaseModel):
    """Base of every configuration section: unknown keys are errors; values are immutable."""

    model_config = ConfigDict(extra="forbid", frozen=True, validate_default=True,
                              validate_assignment=True)


# --------------------------------------------------------------------------------------------
# Sections
# --------------------------------------------------------------------------------------------


class CameraConfig(Section):
    """The downward RGB-D camera (pinhole, square pixels, centred principal point)."""

    width: int = param(640, "px", "image width", ge=16, le=8192)
    height: int = param(480, "px", "image height", ge=16, le=8192)
    hfov_deg: float = param(90.0, "deg", "horizontal field of view of the camera", gt=0, lt=180)


class GridConfig(Section):
    """The belief grid laid over the area."""

    cell_size: float = param(2.0, "m", "edge of one square grid cell", gt=0, le=100)


# --------------------------------------------------------------------------------------------
# The root
# --------------------------------------------------------------------------------------------


class Config(Section):
    """The whole configuration: one attribute per section."""

    camera: CameraConfig = CameraConfig()
    grid: GridConfig = GridConfig()


# --------------------------------------------------------------------------------------------
# Loading, errors, printing
# --------------------------------------------------------------------------------------------


def _range_text(info) -> str:
    """Human-readable allowed range of a field, e.g. '(0, 180]' or '>= 1'."""
    lo = hi = None
    lo_open = hi_open = False
    for m in info.metadata:
        if isinstance(m, at.Ge):
            lo = m.ge
        elif isinstance(m, at.Gt):
            lo, lo_open = m.gt, True
        elif isinstance(m, at.Le):
            hi = m.le
        elif isinstance(m, at.Lt):
            hi, hi_open = m.lt, True
    if lo is not None and hi is not None:
        return f"{'(' if lo_open else '['}{lo:g}, {hi:g}{')' if hi_open else ']'}"
    if lo is not None:
        return f"{'>' if lo_open else '>='} {lo:g}"
    if hi is not None:
        return f"{'<' if hi_open else '<='} {hi:g}"
    return "any"


def _field_at(loc: tuple) -> tuple[str, Any]:
    """Dotted key and FieldInfo (or None) of a pydantic error location."""
    model: Any = Config
    info = None
    keys = []
    for part in loc:
        keys.append(str(part))
        fields = getattr(model, "model_fields", None)
        if fields is not None and part in fields:
            info = fields[part]
            ann = info.annotation
            model = ann if isinstance(ann, type) and issubclass(ann, BaseModel) else None
        else:
            model = None
    return ".".join(keys), info


def _config_error(exc: ValidationError) -> ConfigError:
    lines = []
    for err in exc.errors():
        key, info = _field_at(err["loc"])
        value = err.get("input")
        if err["type"] == "extra_forbidden":
            parent = key.rsplit(".", 1)[0] if "." in key else ""
            lines.append(f"unknown key {key!r}" + (f" in section [{parent}]" if parent else ""))
        elif err["type"] in ("greater_than", "greater_than_equal", "less_than",
                             "less_than_equal") and info is not None:
            unit = (info.json_schema_extra or {}).get("unit", "")
            lines.append(f"{key} = {value!r} is out of range: allowed {_range_text(info)}"
                         f"{' ' + unit if unit else ''} ({info.description})")
        else:
            where = f"{key} = {value!r}: " if key else ""
            lines.append(f"{where}{err['msg']}")
    return ConfigError("; ".join(lines))


def _merge(base: dict, over: dict) -> dict:
    out = dict(base)
    for k, v in over.items():
        if isinstance(v, dict) and isinstance(out.get(k), dict):
            out[k] = _merge(out[k], v)
        else:
            out[k] = v
    return out


def load_config(path: str | Path | None = None, overrides: dict | None = None) -> Config:
    """Defaults, overlaid by the TOML file at ``path`` (if any), then by ``overrides`` (if any)."""
    data: dict = {}
    if path is not None:
        path = Path(path)
        try:
            data = tomllib.loads(path.read_text(encoding="utf-8"))
        except FileNotFoundError:
            raise ConfigError(f"configuration file {str(path)!r} does not exist") from None
        except tomllib.TOMLDecodeError as exc:
            raise ConfigError(f"configuration file {str(path)!r} is not valid TOML: {exc}") from None
    if overrides:
        data = _merge(data, overrides)
    return validate_config(data)


def validate_config(data: dict) -> Config:
    """A plain nested dict -> :class:`Config`, or :class:`ConfigError` saying what is wrong."""
    try:
        return Config.model_validate(data)
    except ValidationError as exc:
        raise _config_error(exc) from None
    except ValueError as exc:  # cross-field checks raise plain ValueError
        raise ConfigError(str(exc)) from None


def replace(cfg: Config, **sections: dict) -> Config:
    """A copy of ``cfg`` with some keys changed, validated like a file: ``replace(cfg, camera={...})``."""
    return validate_config(_merge(cfg.model_dump(), sections))


def _toml_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if math.isinf(value):
            return "inf" if value > 0 else "-inf"
        return repr(value)
    if isinstance(value, str):
        return '"' + value.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(value, list | tuple):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    if isinstance(value, dict):
        return "{ " + ", ".join(f"{k} = {_toml_value(v)}" for k, v in value.items()) + " }"
    raise TypeError(f"cannot write {value!r} as TOML")


def format_config(cfg: Config) -> str:
    """The configuration as commented TOML (unit, range and description after each key)."""
    out = ["# landsite effective configuration", ""]

    def emit(model: BaseModel, prefix: str) -> None:
        scalars, subs = [], []
        for name, info in type(model).model_fields.items():
            value = getattr(model, name)
            (subs if isinstance(value, BaseModel) else scalars).append((name, info, value))
        if scalars and prefix:
            doc = (type(model).__doc__ or "").strip().splitlines()
            out.append(f"[{prefix}]" + (f"  # {doc[0]}" if doc else ""))
        for name, info, value in scalars:
            unit = (info.json_schema_extra or {}).get("unit", "")
            rng = _range_text(info)
            note = ", ".join(p for p in (unit, "" if rng == "any" else rng) if p)
            comment = f"  # {note + ': ' if note else ''}{info.description}"
            if value is None:
                out.append(f"# {name} = (unset){comment}")
            else:
                out.append(f"{name} = {_toml_value(value)}{comment}")
        if scalars and prefix:
            out.append("")
        for name, _, value in subs:
            emit(value, f"{prefix}.{name}" if prefix else name)

    emit(cfg, "")
    return "\n".join(out).rstrip() + "\n"
