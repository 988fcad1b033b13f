"""Loading, validating, changing and printing a configuration, and its errors."""

from __future__ import annotations

import math
import types
import typing
from pathlib import Path
from typing import Any

import annotated_types as at
from pydantic import (
    BaseModel,
    ValidationError,
)

from landsite.config.schema import Config
from landsite.errors import ConfigError, FileFormatError, InputError
from landsite.inputs import parse_toml, read_text
from landsite.validate import clipped, first_of, shown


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


def param_range(section: str, key: str) -> tuple[int, int]:
    """The allowed range [lo, hi] of the whole-number parameter ``section.key`` (for the command-line
    arguments that set it: the range is declared once, here).

    >>> param_range("airsim", "port")
    (1, 65535)
    """
    info = Config.model_fields[section].annotation.model_fields[key]
    lo = hi = None
    for m in info.metadata:
        if isinstance(m, at.Ge):
            lo = int(m.ge)
        elif isinstance(m, at.Gt):
            lo = int(m.gt) + 1
        elif isinstance(m, at.Le):
            hi = int(m.le)
        elif isinstance(m, at.Lt):
            hi = int(m.lt) - 1
    if lo is None or hi is None:
        raise InputError(f"{section}.{key} has no whole-number range")
    return lo, hi


def _is_tagged_union(ann) -> bool:
    """True for a union of several non-None types, whose errors pydantic locates per member."""
    return (typing.get_origin(ann) in (typing.Union, types.UnionType)
            and sum(a is not type(None) for a in typing.get_args(ann)) > 1)


def _field_at(loc: tuple) -> tuple[str, Any]:
    """Dotted key and FieldInfo (or None) of a pydantic error location (union members left out)."""
    model: Any = Config
    info = None
    keys: list[str] = []
    tag = False
    for part in loc:
        if tag:  # the union member pydantic tried ('float', 'list[float]'): not part of the key
            tag = False
            continue
        keys.append(str(part))
        fields = getattr(model, "model_fields", None)
        if fields is not None and part in fields:
            info = fields[part]
            ann = info.annotation
            model = ann if isinstance(ann, type) and issubclass(ann, BaseModel) else None
            tag = _is_tagged_union(ann)
        else:
            model = None
    return ".".join(keys), info


#: What a value of each pydantic type error had to be, in TOML words.
_EXPECTED = {"float_type": "a number", "int_type": "a whole number", "int_from_float": "a whole number",
             "bool_type": "true or false", "string_type": "a string", "list_type": "a list",
             "tuple_type": "a pair [a, b]", "dict_type": "a table", "model_type": "a table"}


def _toml_kind(value) -> str:
    """What ``value`` is, in TOML words (for a wrong-type message)."""
    for kind, name in ((bool, "a boolean"), (str, "a string"), (int, "a whole number"),
                       (float, "a number"), (list, "a list"), (tuple, "a list"), (dict, "a table")):
        if isinstance(value, kind):
            return name
    return f"a {type(value).__name__}"


def _config_error(exc: ValidationError) -> ConfigError:
    lines: list[str] = []
    wrong_type: dict[str, tuple[Any, Any, list[str]]] = {}  # key -> (value, info, expected kinds)
    for err in exc.errors():
        key, info = _field_at(err["loc"])
        value = err.get("input")
        if err["type"] in _EXPECTED:
            entry = wrong_type.setdefault(key, (value, info, []))
            if _EXPECTED[err["type"]] not in entry[2]:
                entry[2].append(_EXPECTED[err["type"]])
            if len(entry[2]) == 1:
                lines.append(key)  # placeholder, filled below in the order the errors came
        elif err["type"] == "extra_forbidden":
            parent = key.rsplit(".", 1)[0] if "." in key else ""
            lines.append(f"unknown key {shown(key, 60)}" + (f" in section [{clipped(parent, 40)}]"
                                                             if parent else ""))
        elif err["type"] in ("greater_than", "greater_than_equal", "less_than",
                             "less_than_equal") and info is not None:
            unit = (info.json_schema_extra or {}).get("unit", "")
            lines.append(f"{key} = {shown(value, 60)} is out of range: allowed {_range_text(info)}"
                         f"{' ' + unit if unit else ''} ({info.description})")
        elif err["type"] == "value_error" and "error" in err.get("ctx", {}):
            msg = str(err["ctx"]["error"])  # a validator's own message, without pydantic's prefix
            msg = clipped(msg, 400)  # a validator's own message, only an absurd value makes it long
            lines.append(msg if not key or msg.startswith(key) else f"{key} = {shown(value, 60)}: {msg}")
        else:
            where = f"{clipped(key, 60)} = {shown(value, 60)}: " if key else ""
            lines.append(f"{where}{clipped(err['msg'], 120)}")
    for key, (value, info, expected) in wrong_type.items():
        unit = (info.json_schema_extra or {}).get("unit", "") if info is not None else ""
        hint = ""
        if isinstance(value, str) and "true or false" in expected:
            hint = ": write true or false, without quotes"
        elif isinstance(value, str) and ("a number" in expected or "a whole number" in expected):
            hint = ": write the number without quotes"
        lines[lines.index(key)] = (f"{key} = {shown(value, 60)} is {_toml_kind(value)}; it must be "
                                   f"{' or '.join(expected)}{f' ({unit})' if unit else ''}{hint}")
    return ConfigError(first_of(lines, 3))


def _merge(base: dict, over: dict) -> dict:
    out = dict(base)
    for k, v in over.items():
        if isinstance(v, dict) and isinstance(out.get(k), dict):
            out[k] = _merge(out[k], v)
        else:
            out[k] = v
    return out


#: Largest configuration file (bytes): the whole schema, commented, is about 30 kB.
CONFIG_LIMIT = 1 << 20


#: Most entries (keys and list items, all sections together) and deepest nesting of a configuration:
#: the schema has a few hundred entries, four deep.
MAX_ENTRIES, MAX_DEPTH = 10_000, 16


def load_config(path: str | Path | None = None, overrides: dict | None = None) -> Config:
    """Defaults, overlaid by the TOML file at ``path`` (if any; a regular UTF-8 file of at most
    :data:`CONFIG_LIMIT` bytes), then by ``overrides`` (if any)."""
    data: dict = {}
    if path is not None:
        path = Path(path)
        try:
            data = parse_toml(read_text(path, "configuration file", CONFIG_LIMIT),
                              f"configuration file {shown(str(path))}")
        except FileFormatError as exc:
            raise ConfigError(str(exc)) from None
    if overrides:
        data = _merge(data, overrides)
    return validate_config(data)


def validate_config(data: dict) -> Config:
    """A plain nested dict -> :class:`Config`, or :class:`ConfigError` saying what is wrong (the
    first problems and how many more: one line of bounded length)."""
    _check_size(data)
    try:
        return Config.model_validate(data)
    except ValidationError as exc:
        raise _config_error(exc) from None
    except ValueError as exc:  # cross-field checks raise plain ValueError
        raise ConfigError(clipped(str(exc), 400)) from None


def _check_size(data) -> None:
    """Refuse a configuration of more than :data:`MAX_ENTRIES` entries or nested deeper than
    :data:`MAX_DEPTH` before the schema walks it."""
    entries, stack = 0, [(data, "", 0)]
    while stack:
        value, where, depth = stack.pop()
        if not isinstance(value, dict | list | tuple):
            continue
        if depth >= MAX_DEPTH:
            raise ConfigError(f"the configuration is nested more than {MAX_DEPTH} deep at {shown(where, 60)}")
        entries += len(value)
        if entries > MAX_ENTRIES:
            raise ConfigError(f"the configuration has more than {MAX_ENTRIES} entries (keys and list items); "
                              f"the schema has a few hundred (landsite config --show lists them)")
        items = value.items() if isinstance(value, dict) else enumerate(value)
        stack.extend((v, f"{where}.{k}" if where else str(k), depth + 1) for k, v in items)


#: The parameters that name a file, by section and key.
FILE_PARAMETERS = (("segmentation", "weights"), ("airsim", "prior_labels"), ("airsim", "prior_heights"),
                   ("airsim", "segmentation"))


def check_named_files(cfg: Config) -> None:
    """Raise :class:`ConfigError` naming the first parameter of :data:`FILE_PARAMETERS` that is set to
    something other than an existing regular file (a missing path, a directory, a device such as
    ``/dev/zero``, a FIFO)."""
    import os
    import stat

    for section, key in FILE_PARAMETERS:
        value = getattr(getattr(cfg, section), key)
        if value is None:
            continue
        try:
            mode = os.stat(value).st_mode
        except (OSError, ValueError) as exc:
            raise ConfigError(f"{section}.{key} = {shown(value, 80)} cannot be read: "
                              f"{getattr(exc, 'strerror', None) or exc}") from None
        if not stat.S_ISREG(mode):
            what = "a directory" if stat.S_ISDIR(mode) else "a device, FIFO or socket"
            raise ConfigError(f"{section}.{key} = {shown(value, 80)} is {what}, not a regular file")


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
            if isinstance(value, dict) and value and all(isinstance(v, BaseModel) for v in value.values()):
                subs += [(f"{name}.{key}", info, v) for key, v in value.items()]  # [section.name.key]
            else:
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
