"""Shared machinery of the YAML file loaders: the error type, YAML reading, pydantic error messages.

Every problem with a robot or scene file surfaces as one :class:`SceneError` whose message
reads ``FILE: FIELD: PROBLEM``, so a user can fix the file without a traceback.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError


class SceneError(ValueError):
    """A robot or scene file (or mapping) is invalid. The message names file, field and problem."""

    def __init__(self, source: str | Path | None, field: str | None, problem: str) -> None:
        self.source = str(source) if source is not None else "<scene>"
        self.field = field or ""
        self.problem = problem
        where = f"{self.source}: {self.field}: " if self.field else f"{self.source}: "
        super().__init__(where + problem)


class Strict(BaseModel):
    """Base of the file schemas: unknown keys are errors (they are usually typos), values immutable."""

    model_config = ConfigDict(extra="forbid", frozen=True)


Finite = Annotated[float, Field(allow_inf_nan=False)]
Positive = Annotated[float, Field(gt=0, allow_inf_nan=False)]
NonNegative = Annotated[float, Field(ge=0, allow_inf_nan=False)]
Vec3 = tuple[Finite, Finite, Finite]


def field_path(loc: tuple[Any, ...]) -> str:
    """``("sections", 0, "radius")`` -> ``"sections[0].radius"``; drops pydantic's union tags."""
    out = ""
    for part in loc:
        if isinstance(part, int):
            out += f"[{part}]"
        elif isinstance(part, str) and ("[" in part or part.startswith("function-")):
            continue  # a union member tag such as 'tuple[float, float, float]'
        else:
            out += ("." if out else "") + str(part)
    return out


def raise_validation(exc: ValidationError, source, prefix: str = "") -> None:
    """Turn the first pydantic error into a SceneError (naming how many more there were)."""
    errors = exc.errors(include_url=False)
    first = errors[0]
    msg = first["msg"].removeprefix("Value error, ").removeprefix("Assertion failed, ")
    if first["type"] == "extra_forbidden":
        msg = "unknown field (check the spelling; see docs/ARCHITECTURE.md §4 and the README for the format)"
    elif first["type"] == "missing":
        msg = "required field is missing"
    inp = first.get("input")
    if first["type"] not in ("missing", "extra_forbidden") and not isinstance(inp, dict | list):
        msg += f", got {inp!r}"
    if len(errors) > 1:
        msg += f" (and {len(errors) - 1} more problem{'s' if len(errors) > 2 else ''})"
    path = field_path(first["loc"])
    if prefix:
        path = prefix + ("." + path if path and not path.startswith("[") else path)
    raise SceneError(source, path, msg) from None


def read_yaml(path: Path) -> Any:
    """Parse a YAML file; unreadable or malformed files raise SceneError naming the line."""
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise SceneError(path, None, "file not found") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise SceneError(path, None, f"cannot read the file: {exc}") from None
    try:
        return yaml.safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark is not None else ""
        problem = getattr(exc, "problem", None) or str(exc)
        raise SceneError(path, None, f"malformed YAML{where}: {problem}") from None
