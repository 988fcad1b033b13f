"""The base of every section (``Section``, ``param``) and the shipped data the defaults come from."""

from __future__ import annotations

import tomllib
from pathlib import Path
from typing import Any

from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
)

#: The shipped calibration of the shipped BiSeNet (``landsite calibrate``, provenance in the JSON file
#: beside it): the defaults of the levels, the sensor model, the site model and the priors below are
#: its values, read from this one file (docs/calibration.md).
CALIBRATION_FILE = Path(__file__).resolve().parents[1] / "data" / "calibration" / "bisenet.toml"


_SHIPPED = tomllib.loads(CALIBRATION_FILE.read_text(encoding="utf-8"))


#: The oracle's fitted degradation (its rates and persistence): the [oracle] defaults.
ORACLE_FILE = CALIBRATION_FILE.with_name("oracle.toml")


_ORACLE_FIT: dict[str, Any] = tomllib.loads(ORACLE_FILE.read_text(encoding="utf-8"))["oracle"]


def param(default: Any, unit: str, description: str, *, ge: float | None = None,
          gt: float | None = None, le: float | None = None, lt: float | None = None) -> Any:
    """Declare one parameter: default, unit ('' if none), one-line description and range."""
    return Field(default, ge=ge, gt=gt, le=le, lt=lt, description=description,
                 json_schema_extra={"unit": unit})


class Section(BaseModel):
    """Base of every configuration section: unknown keys are errors; values are immutable and of
    their declared type (strict: no string-to-number or string-to-bool coercion)."""

    model_config = ConfigDict(extra="forbid", frozen=True, validate_default=True,
                              validate_assignment=True, strict=True)
