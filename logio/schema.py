"""JSON conventions of the logs: non-finite floats, and a checker for the JSON Schema
subset our schemas use. Pure, no I/O.

Non-finite floats: JSON has no NaN or infinity (orjson would write ``null``). A writer
that must keep them (the GCS recorder's decoded MAVLink fields) writes the strings
``"NaN"``, ``"Infinity"`` and ``"-Infinity"`` instead, and marks such a field in its
schema with the annotation ``"nonFinite": ["NaN", "Infinity", "-Infinity"]`` beside
``"type": "number"`` (an array of them: on ``items``). The type stays the single
``"number"`` because Foxglove's JSON Schema parser refuses a channel whose field has a
``type`` list, ``anyOf`` or ``oneOf`` (and Lichtblick drops such a field), and the logs
must open there as they are; a strict validator therefore flags the rare non-finite
string. ``non_finite_fields(schema)`` finds the marked fields (also the stricter form
``{"type": ["number", "string"], "pattern": NON_FINITE_PATTERN}``, which the writer can
switch to in ``number_or_non_finite_schema``), and the reader turns the strings back
into floats in those fields only (a STATUSTEXT saying "NaN" stays a string). ``null``
(older recordings, the onboard log) still reads as NaN in columns
(docs/architecture.md, "The logs").
"""

from __future__ import annotations

import math
import re
from collections.abc import Iterable
from typing import Any

NON_FINITE_STRINGS: dict[str, float] = {"NaN": math.nan, "Infinity": math.inf, "-Infinity": -math.inf}
NON_FINITE_PATTERN = "^(NaN|Infinity|-Infinity)$"
#: bytes that show a JSON message may hold one of those strings (a cheap test before a walk)
NON_FINITE_MARKERS = (b'"NaN"', b'Infinity"')


NON_FINITE_KEYWORD = "nonFinite"  #: the schema annotation that marks such a field


def number_or_non_finite_schema() -> dict[str, Any]:
    """The schema of one float that may be written as a non-finite string (see the module
    docstring for why its type stays "number")."""
    return {"type": "number", NON_FINITE_KEYWORD: list(NON_FINITE_STRINGS)}


def encode_non_finite(value: float) -> float | str:
    """A float as written to JSON: itself if finite, else its string."""
    if math.isfinite(value):
        return value
    return "NaN" if math.isnan(value) else ("Infinity" if value > 0 else "-Infinity")


def _allows_non_finite(schema: Any) -> bool:
    if not isinstance(schema, dict):
        return False
    if schema.get(NON_FINITE_KEYWORD) == list(NON_FINITE_STRINGS):
        return True
    types = schema.get("type")
    names = [types] if isinstance(types, str) else list(types or ())
    return "number" in names and "string" in names and schema.get("pattern") == NON_FINITE_PATTERN


def non_finite_fields(schema: Any) -> frozenset[str]:
    """Names of the top-level fields whose values (or array items) may be non-finite strings."""
    if not isinstance(schema, dict):
        return frozenset()
    out = set()
    for name, prop in (schema.get("properties") or {}).items():
        if _allows_non_finite(prop) or (isinstance(prop, dict) and _allows_non_finite(prop.get("items"))):
            out.add(name)
    return frozenset(out)


def has_non_finite_marker(data: bytes | memoryview) -> bool:
    """True if the JSON bytes may hold a non-finite string (then restore_non_finite is needed)."""
    raw = bytes(data) if isinstance(data, memoryview) else data
    return any(m in raw for m in NON_FINITE_MARKERS)


def restore_non_finite(obj: Any, fields: Iterable[str]) -> Any:
    """Turn "NaN"/"Infinity"/"-Infinity" back into floats in the named fields of a decoded
    message (in place; returns obj). Other strings and other fields are left alone."""
    if not isinstance(obj, dict):
        return obj
    table = NON_FINITE_STRINGS
    for name in fields:
        value = obj.get(name)
        if isinstance(value, str):
            if value in table:
                obj[name] = table[value]
        elif isinstance(value, list):
            obj[name] = [table.get(v, v) if isinstance(v, str) else v for v in value]
    return obj


# --- a checker for the subset of JSON Schema our logs use ---------------------------------

_JSON_TYPES = {
    "object": lambda v: isinstance(v, dict),
    "array": lambda v: isinstance(v, list),
    "string": lambda v: isinstance(v, str),
    "integer": lambda v: isinstance(v, int) and not isinstance(v, bool),
    "number": lambda v: isinstance(v, (int, float)) and not isinstance(v, bool),
    "boolean": lambda v: isinstance(v, bool),
    "null": lambda v: v is None,
}


def schema_errors(schema: dict[str, Any], value: Any, where: str = "$") -> list[str]:
    """Check a decoded message against the subset of JSON Schema our logs use (type,
    properties, required, items, minItems, maxItems, minimum, maximum, maxLength, pattern,
    const, enum, anyOf, oneOf). Returns the problems found (empty list: conforms). Not a
    general validator."""
    errors: list[str] = []
    # the logs' own conventions (module docstring): a number field may hold one of the
    # non-finite strings it lists; a field marked nullable may be null
    if isinstance(value, str) and value in schema.get(NON_FINITE_KEYWORD, ()):
        return []
    if value is None and schema.get("nullable") is True:
        return []
    for key, need_one in (("anyOf", False), ("oneOf", True)):
        options = schema.get(key)
        if options is not None:
            fits = sum(1 for sub in options if not schema_errors(sub, value, where))
            if fits == 0 or (need_one and fits > 1):
                return [f"{where}: fits {fits} of the {key} options"]
    if "const" in schema and value != schema["const"]:
        return [f"{where}: {value!r} is not {schema['const']!r}"]
    if "enum" in schema and value not in schema["enum"]:
        return [f"{where}: {value!r} is not one of {schema['enum']!r}"]
    types = schema.get("type")
    if types is not None:
        names = [types] if isinstance(types, str) else list(types)
        unknown = [t for t in names if t not in _JSON_TYPES]
        if unknown:
            return [f"{where}: schema has unknown type {unknown}"]
        if not any(_JSON_TYPES[t](value) for t in names):
            return [f"{where}: {type(value).__name__} is not {types}"]
    if isinstance(value, dict):
        for key in schema.get("required", ()):
            if key not in value:
                errors.append(f"{where}: missing required {key!r}")
        for key, sub in schema.get("properties", {}).items():
            if key in value:
                errors += schema_errors(sub, value[key], f"{where}.{key}")
    elif isinstance(value, list):
        if "minItems" in schema and len(value) < schema["minItems"]:
            errors.append(f"{where}: {len(value)} items < minItems {schema['minItems']}")
        if "maxItems" in schema and len(value) > schema["maxItems"]:
            errors.append(f"{where}: {len(value)} items > maxItems {schema['maxItems']}")
        if "items" in schema:
            for i, item in enumerate(value):
                errors += schema_errors(schema["items"], item, f"{where}[{i}]")
    elif isinstance(value, str):
        if "maxLength" in schema and len(value) > schema["maxLength"]:
            errors.append(f"{where}: string longer than {schema['maxLength']}")
        if "pattern" in schema and re.search(schema["pattern"], value) is None:
            errors.append(f"{where}: {value!r} does not match {schema['pattern']!r}")
    elif isinstance(value, (int, float)) and not isinstance(value, bool):
        if "minimum" in schema and value < schema["minimum"]:
            errors.append(f"{where}: {value} < minimum {schema['minimum']}")
        if "maximum" in schema and value > schema["maximum"]:
            errors.append(f"{where}: {value} > maximum {schema['maximum']}")
    return errors
