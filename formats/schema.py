"""The pydantic side of the file formats: the strict schema base, number types and the
translation of pydantic's errors into :class:`InputError`. Imported by the schema modules
(``_robot_schema``, ``_scene_schema``, ``_plan_schema``) when a document is validated, so a
process that reads no document (a one-shot plan of a cached scene) never imports pydantic."""

from __future__ import annotations

import contextlib
from typing import Annotated, Any

from trunkplan.standins import DeferredNames, stand_ins

from .common import DOCS, MAX_ANGLE, MAX_COORD, MAX_CURVATURE, MAX_DURATION, MAX_LENGTH, MAX_NAME, MAX_TEXT, kind_of
from .errors import FieldError, InputError, join_field

# pydantic's plugin lookup takes ``entry_points`` from importlib.metadata at its import, which brings
# email, zipfile, csv and socket (10–30 ms of a one-shot plan); it is called only where pydantic
# plugins are enabled (never where PYDANTIC_DISABLE_PLUGINS is set, as ``trunkplan plan`` sets it):
# imported with a stand-in that imports importlib.metadata when pydantic first looks plugins up.
with stand_ins({"importlib.metadata": DeferredNames("importlib.metadata")}), contextlib.suppress(ImportError):
    import pydantic.plugin._loader  # noqa: F401  (private: where pydantic moves it, nothing is deferred)
from pydantic import BaseModel, ConfigDict, Field, ValidationError


class Strict(BaseModel):
    """Base of every file schema: unknown keys are errors (they are usually typos), values immutable."""

    model_config = ConfigDict(extra="forbid", frozen=True)


def no_items() -> list:
    """``default_factory`` of an empty list. Not ``list`` itself: pydantic asks a default factory's
    signature, and for a builtin that means parsing its text signature (importing tokenize and
    compiling its regular expressions: 6–10 ms of the first validation in a process)."""
    return []


def no_entries() -> dict:
    """``default_factory`` of an empty mapping (see :func:`no_items`)."""
    return {}


# strict numbers: ``true`` or ``"0.3"`` is not a number in any trunkplan file (an int is)
Finite = Annotated[float, Field(strict=True, allow_inf_nan=False)]
Positive = Annotated[float, Field(strict=True, gt=0, allow_inf_nan=False)]
NonNegative = Annotated[float, Field(strict=True, ge=0, allow_inf_nan=False)]
Int = Annotated[int, Field(strict=True)]

Coord = Annotated[float, Field(strict=True, ge=-MAX_COORD, le=MAX_COORD, allow_inf_nan=False)]
Length = Annotated[float, Field(strict=True, ge=0, le=MAX_LENGTH, allow_inf_nan=False)]
PositiveLength = Annotated[float, Field(strict=True, gt=0, le=MAX_LENGTH, allow_inf_nan=False)]
Curvature = Annotated[float, Field(strict=True, ge=0, le=MAX_CURVATURE, allow_inf_nan=False)]
Angle = Annotated[float, Field(strict=True, ge=-MAX_ANGLE, le=MAX_ANGLE, allow_inf_nan=False)]
Duration = Annotated[float, Field(strict=True, ge=0, le=MAX_DURATION, allow_inf_nan=False)]
Name = Annotated[str, Field(min_length=1, max_length=MAX_NAME)]
Text = Annotated[str, Field(max_length=MAX_TEXT)]
Vec3 = tuple[Coord, Coord, Coord]



_UNION_TAGS = {"float", "int", "str", "bool", "list", "dict", "tuple", "none"}


def field_path(loc: tuple[Any, ...]) -> str:
    """``("sections", 0, "radius")`` -> ``"sections[0].radius"``; drops pydantic's union tags."""
    out = ""
    for part in loc:
        if isinstance(part, int):
            out += f"[{part}]"
        elif isinstance(part, str) and ("[" in part or part.startswith(("function-", "constrained-"))
                                        or part in _UNION_TAGS):
            continue  # a union member tag such as 'tuple[float, float, float]' or 'float'
        else:  # a key the input made up is cut as quoted values are (a 10 000-character key was echoed whole)
            key = str(part)
            out += ("." if out else "") + (key if len(key) <= MAX_KEY else key[:MAX_KEY - 1] + "…")
    return out


#: characters of a mapping key a field path shows, at most (as a quoted value: 40)
MAX_KEY = 40


#: the fields of a query's ``goal`` (a query that has one of them itself put it a level too high)
_GOAL_FIELDS = frozenset({"tip", "tolerance", "direction", "angle_tolerance", "path", "redundancy", "section_end",
                          "orientation"})


def _message(err: dict) -> str:
    kind = err["type"]
    if kind == "extra_forbidden":
        loc = err.get("loc", ())
        if len(loc) >= 3 and loc[0] == "queries" and loc[-1] in _GOAL_FIELDS:  # a goal's field beside it
            return f"unknown field of a query: {loc[-1]!r} belongs in its goal (goal: {{{loc[-1]}: ...}}; {DOCS})"
        return f"unknown field (check the spelling; {DOCS})"
    if kind == "missing":
        return "required field is missing"
    msg = err["msg"].removeprefix("Value error, ").removeprefix("Assertion failed, ")
    inp = err.get("input")
    if not isinstance(inp, dict | list | tuple):
        got = repr(inp)
        # short: a detail names the field and the problem, it never replays a long input
        msg += f", got {got if len(got) <= 40 else got[:37] + '...'}"
    return msg


def _error_path(err: dict) -> str:
    """The error's field; a model validator's :class:`FieldError` names a field of its model."""
    path = field_path(err["loc"])
    cause = (err.get("ctx") or {}).get("error")
    return join_field(path, cause.field) if isinstance(cause, FieldError) else path


def _too_few_items(first: dict, errors: list[dict]) -> tuple[str, str] | None:
    """(the list's field, "expected N numbers, got M") when ``first`` is an item missing from a
    fixed-length list (``tip: [0.1, 0.2]``), else None; N is the largest missing index + 1."""
    loc, inp = first["loc"], first.get("input")
    if first["type"] != "missing" or not loc or not isinstance(loc[-1], int) or not isinstance(inp, list):
        return None
    parent = loc[:-1]
    n = 1 + max(e["loc"][-1] for e in errors if e["type"] == "missing" and e["loc"][:-1] == parent)
    return field_path(parent), f"expected {n} numbers, got {len(inp)}"


def raise_validation(exc: ValidationError, source, prefix: str = "") -> None:
    """Turn pydantic's first error into an InputError (naming how many more there were).

    Unknown fields are reported first: a misspelt key also makes its correct twin "missing",
    and the typo is what the user must fix.
    """
    errors = exc.errors(include_url=False)
    errors.sort(key=lambda e: e["type"] != "extra_forbidden")
    first = errors[0]
    path = _error_path(first)
    short = _too_few_items(first, errors)
    if short is not None:  # a fixed-length list (a point) with items missing: one problem of the list
        path, msg = short
        errors = [first] + [e for e in errors[1:] if field_path(e["loc"][:-1]) != path or e["type"] != "missing"]
    else:
        msg = _message(first)
    # the members of a union each report the same field: that is one problem, not several
    others = {_error_path(e) for e in errors[1:]} - {path}
    if len(errors) > 1 and not others and any(isinstance(p, str) and ("[" in p or p in _UNION_TAGS)
                                              for p in first["loc"]):
        msg = f"does not match any accepted form ({msg})"
    if others:  # named, so that the next run is not the first time the user hears of them
        named = sorted(str(join_field(prefix, o)) for o in others)
        more = ", ".join(named[:3]) + (", …" if len(named) > 3 else "")
        msg += f" (and {len(others)} more problem{'s' if len(others) > 1 else ''}: {more})"
    raise InputError(source, join_field(prefix, path), msg) from None


def validate(model: type[BaseModel], data: Any, source, prefix: str = "", what: str = "mapping"):
    """``model.model_validate(data)`` with errors as InputError; ``data`` must be a mapping."""
    if not isinstance(data, dict):
        raise InputError(source, prefix or None, f"expected a {what}, got {kind_of(data)}")
    try:
        return model.model_validate(data)
    except ValidationError as exc:
        raise_validation(exc, source, prefix)


