"""Machinery shared by the format modules: YAML/JSON reading, canonical JSON hashing and the
physical-plausibility bounds. The pydantic schema base and number types (``Strict``, ``Finite``,
``validate``, …) are in :mod:`.schema`; they are still importable from here."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Any

from .errors import InputError

# Physical-plausibility bounds (README "Threat model"): far beyond any trunk or workcell, small
# enough that no arithmetic on them overflows or allocates without bound. Checked by the schema,
# before any work is done with a value.
MAX_LENGTH = 20.0  #: [m] section length, dead length, obstacle size (the paper-units scene is 14 long)
MAX_CURVATURE = 1000.0  #: [1/m]
MAX_COORD = 100.0  #: [m] |coordinate| of a position, tip or point
MAX_ANGLE = 1000.0  #: [rad] or [deg]: any angle, well beyond a few turns
MAX_DURATION = 1e7  #: [s] a time in a trajectory or a plan's metrics (four months: a slow robot's plan may be long)
MAX_SEED = 2**32 - 1  #: a query's seed, at most (attempt i of a plan uses seed + i)
MAX_NAME = 64  #: characters of a robot, section, obstacle, query or scene name
MAX_TEXT = 4096  #: characters of a description
PLAN_ID_MAX = 64  #: characters of a plan's id (a path segment of the API; the store's column is as wide)
DOCS = "see the README's \"Files\" section for the format"

#: names of :mod:`.schema` that this module re-exports on first use (PEP 562): importing it does not import pydantic
_SCHEMA_NAMES = frozenset({"Strict", "Finite", "Positive", "NonNegative", "Int", "Coord", "Length", "PositiveLength",
                           "Curvature", "Angle", "Duration", "Name", "Text", "Vec3", "field_path", "raise_validation",
                           "validate"})


def __getattr__(name: str):
    if name in _SCHEMA_NAMES:
        from . import schema

        return getattr(schema, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


#: A robot, scene or plan file is at most this [bytes] (the service takes bodies of 5 MiB): a file of
#: 400 000 obstacles took 82 s and 2.4 GB to parse before its list's limit could refuse it.
MAX_DOCUMENT_BYTES = 16 * 1024 * 1024


def kind_of(value: Any) -> str:
    """What a parsed value is, in the words of a JSON or YAML document (not a Python type name)."""
    if value is None:
        return "nothing (an empty document, or null)"
    for types, word in ((bool, "true/false"), ((int, float), "a number"), (str, "text"), (list, "a list"),
                        (dict, "a mapping")):
        if isinstance(value, types):
            return word
    return type(value).__name__


def read_text(path: Path, what: str = "file") -> str:
    try:
        size = Path(path).stat().st_size
        if size > MAX_DOCUMENT_BYTES and Path(path).is_file():
            raise InputError(path, None, f"the {what} is {size / 2**20:.1f} MiB, over the limit of "
                             f"{MAX_DOCUMENT_BYTES // 2**20} MiB for a trunkplan document (meshes and point clouds "
                             "go in files of their own)")
        with open(path, "rb") as f:  # at most the limit, from a pipe or a device too (/dev/zero)
            data = f.read(MAX_DOCUMENT_BYTES + 1)
        if len(data) > MAX_DOCUMENT_BYTES:
            raise InputError(path, None, f"the {what} is over the limit of {MAX_DOCUMENT_BYTES // 2**20} MiB for a "
                             "trunkplan document")
        return data.decode("utf-8")
    except FileNotFoundError:
        raise InputError(path, None, f"{what} not found") from None
    except IsADirectoryError:
        raise InputError(path, None, f"expected a {what}, got a folder") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(path, None, f"cannot read the {what}: {getattr(exc, 'strerror', None) or exc}") from None


#: A float with an exponent and no dot (``8e-2``, ``1E6``): YAML 1.2 reads it as a number, PyYAML's
#: YAML 1.1 rules as a string, which the schema then refuses as "not a number".
_EXPONENT_FLOAT = r"^[-+]?[0-9][0-9_]*[eE][-+]?[0-9]+$"
_LOADERS: dict[str, type] = {}


def _loader(kind: str):
    """PyYAML's safe loader (``kind``: "c" for libyaml's, "py" for the pure-Python one, whose errors
    read better) with exponent floats read as numbers and a key given twice in one mapping an error
    (PyYAML keeps the last one silently: an obstacle's ``radius`` written twice was its second)."""
    if kind not in _LOADERS:
        import re

        import yaml
        from yaml.constructor import ConstructorError, SafeConstructor

        base = getattr(yaml, "CSafeLoader", yaml.SafeLoader) if kind == "c" else yaml.SafeLoader

        class Loader(base):
            def construct_mapping(self, node, deep=False):
                if isinstance(node, yaml.MappingNode):
                    seen = set()
                    for key_node, _ in node.value:
                        if key_node.tag == "tag:yaml.org,2002:merge" or not isinstance(key_node, yaml.ScalarNode):
                            continue
                        key = self.construct_object(key_node)
                        if key in seen:
                            raise ConstructorError("while reading a mapping", node.start_mark,
                                                   f"the key {key!r} is given twice", key_node.start_mark)
                        seen.add(key)
                return SafeConstructor.construct_mapping(self, node, deep)

        Loader.yaml_implicit_resolvers = {k: list(v) for k, v in base.yaml_implicit_resolvers.items()}
        Loader.add_implicit_resolver("tag:yaml.org,2002:float", re.compile(_EXPONENT_FLOAT), list("-+0123456789"))
        # A date is text in a trunkplan document (`name: 2024-01-01` is a name, not a datetime.date),
        # and binary values are none of its types (`!!binary` bytes passed as a name)
        Loader.add_constructor("tag:yaml.org,2002:timestamp", SafeConstructor.construct_yaml_str)

        def no_binary(loader, node):
            raise ConstructorError(None, None, "a binary value (!!binary) is not part of a trunkplan document",
                                   node.start_mark)

        Loader.add_constructor("tag:yaml.org,2002:binary", no_binary)
        _LOADERS[kind] = Loader
    return _LOADERS[kind]


#: levels of nesting of a document, at most (a scene has about 8): deeper ones are refused whole,
#: before anything recursive (the schema, hashing) meets them
MAX_DEPTH = 64
_TOO_DEEP = f"nested too deeply (more than {MAX_DEPTH} levels)"


#: Values (numbers, strings, lists, mappings) a document may hold at most, counted as its aliases
#: expand: YAML anchors make a short file a tree of 10^9 values (an "alias bomb").
MAX_VALUES = 10_000_000


def _depth_checked(doc: Any, source, kind: str) -> Any:
    """``doc`` when it nests at most MAX_DEPTH levels and holds at most MAX_VALUES values, a value
    shared through YAML aliases counted each time it appears; else InputError. Without recursion,
    and in time linear in the distinct values: each shared list or mapping is sized once."""
    if not isinstance(doc, dict | list):
        return doc
    sizes: dict[int, tuple[int, int]] = {}  # id of a list or mapping -> (values it holds, itself included; levels)
    stack: list = [(doc, 1, None)]
    while stack:
        node, depth, subs = stack.pop()
        if subs is not None:  # its lists and mappings are sized: now the node itself
            size = 1 + len(node) - len(subs) + sum(sizes[id(c)][0] for c in subs)
            if size > MAX_VALUES:
                raise InputError(source, None, f"the document holds more than {MAX_VALUES} values (YAML "
                                 "aliases count each time they are used)")
            sizes[id(node)] = (size, 1 + max((sizes[id(c)][1] for c in subs), default=0))
            continue
        if id(node) in sizes:  # shared (an alias): as deep here as its levels reach
            depth += sizes[id(node)][1] - 1
        if depth > MAX_DEPTH:
            raise InputError(source, None, f"not {kind}: {_TOO_DEEP}")
        if id(node) in sizes:
            continue
        subs = [c for c in (node.values() if isinstance(node, dict) else node) if isinstance(c, dict | list)]
        stack.append((node, depth, subs))
        stack.extend((c, depth + 1, None) for c in subs)  # a sized one again too: its depth here is checked
    return doc


def _too_long(exc: ValueError) -> str:
    """The problem of a ValueError out of a parser: Python's limit on an integer's digits."""
    import sys

    if "digits" not in str(exc):
        raise exc
    return f"an integer has more than {sys.get_int_max_str_digits()} digits"


def parse_yaml(text: str, source) -> Any:
    """Parse YAML text; malformed text raises InputError naming the line."""
    import yaml  # here, not at import: a one-shot plan of a cached scene reads no YAML

    try:
        return _depth_checked(yaml.load(text, Loader=_loader("c")), source, "YAML")
    except yaml.YAMLError:
        pass  # the message comes from PyYAML's own loader: libyaml words its errors differently
    except RecursionError:
        raise InputError(source, None, f"not YAML: {_TOO_DEEP}") from None
    except ValueError as exc:  # an integer past Python's limit on digits (int_max_str_digits)
        raise InputError(source, None, f"not YAML: {_too_long(exc)}") from None
    try:
        return _depth_checked(yaml.load(text, Loader=_loader("py")), source, "YAML")
    except RecursionError:
        raise InputError(source, None, f"not YAML: {_TOO_DEEP}") from None
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark is not None else ""
        problem = getattr(exc, "problem", None) or str(exc)
        raise InputError(source, None, f"malformed YAML{where}: {problem}") from None


def read_yaml(path: str | Path) -> Any:
    """Parse a YAML file; unreadable or malformed files raise InputError naming the line."""
    return parse_yaml(read_text(Path(path)), path)


def parse_json(text: str, source) -> Any:
    try:
        return _depth_checked(json.loads(text), source, "JSON")
    except RecursionError:
        raise InputError(source, None, f"not JSON: {_TOO_DEEP}") from None
    except json.JSONDecodeError as exc:
        raise InputError(source, None, f"not JSON: {exc.msg} at line {exc.lineno}, column {exc.colno}") from None
    except ValueError as exc:  # Python's limit on the digits of an integer (int_max_str_digits)
        raise InputError(source, None, f"not JSON: {_too_long(exc)}") from None


def read_json(path: str | Path, what: str = "file") -> Any:
    """Parse a JSON file; unreadable or malformed files raise InputError."""
    return parse_json(read_text(Path(path), what), path)


def canonical_json(data: Any) -> str:
    """Sorted keys, no whitespace, floats as Python's repr (what ``json.dumps`` writes)."""
    return json.dumps(data, sort_keys=True, separators=(",", ":"), ensure_ascii=False, allow_nan=False)


def sha256_hex(data: Any) -> str:
    """SHA-256 hex of :func:`canonical_json` of ``data`` (UTF-8)."""
    return hashlib.sha256(canonical_json(data).encode("utf-8")).hexdigest()
