"""Our versioned schemas (`schemas/*.json`): loading, version checks, and validation.

A schema file is one JSON object with a semver `version` ("MAJOR.MINOR.PATCH") and either
- a JSON-schema subset for JSON documents: `type`, `required`, `properties`, `items`, `enum`
  (plus `const`, `pattern`, `additionalProperties`, `minItems`/`maxItems`, `minimum`/`maximum`), or
- `columns` for a Parquet/Arrow table: a list of `{"name", "type", "nullable"}` (or a mapping
  name -> type). A type is an Arrow type string (`int64`, `list<double>`, ...) or a JSON family
  (`string`, `integer`, `number`, `boolean`, `array`, `object`).
See schemas/README.md for the versioning rules (a major bump is incompatible; readers refuse
majors they do not know).
"""

from __future__ import annotations

import logging
import re
from typing import Any

from pipeline.errors import PipelineError

log = logging.getLogger(__name__)

SEMVER = re.compile(r"^(\d+)\.(\d+)\.(\d+)$")
JSON_TYPES: dict[str, tuple[type, ...]] = {
    "string": (str,), "integer": (int,), "number": (int, float), "boolean": (bool,),
    "array": (list, tuple), "object": (dict,), "null": (type(None),),
}


class SchemaError(PipelineError):
    """A document or table does not match its schema (the message lists every problem found)."""

    def __init__(self, schema: str, problems: list[str]) -> None:
        self.schema = schema
        self.problems = problems
        shown = "; ".join(problems[:10]) + (f"; ... ({len(problems) - 10} more)" if len(problems) > 10 else "")
        super().__init__(f"does not match schema {schema!r}: {shown}")


def load(schema: str | dict[str, Any]) -> dict[str, Any]:
    """A schema by name (packaged `schemas/<name>.json`) or as a dict (returned unchanged)."""
    if isinstance(schema, dict):
        return schema
    from pipeline.resources import load_schema

    return load_schema(schema)


def _name(schema: str | dict[str, Any]) -> str:
    return schema if isinstance(schema, str) else str(schema.get("name") or schema.get("title") or "<inline>")


def parse_version(version: str) -> tuple[int, int, int]:
    m = SEMVER.match(str(version))
    if not m:
        raise PipelineError(f"schema version {version!r} is not MAJOR.MINOR.PATCH")
    return int(m.group(1)), int(m.group(2)), int(m.group(3))


def schema_version(name: str | dict[str, Any]) -> str:
    """The version string ("1.2.0") of a packaged schema."""
    doc = load(name)
    version = doc.get("version", doc.get("schema_version"))
    if version is None:
        raise PipelineError(f"schema {_name(name)!r} has no 'version'")
    parse_version(version)
    return str(version)


def check_compatible(found: str, name: str | dict[str, Any]) -> None:
    """Refuse data written under a schema major this package does not know.

    `found` is the version recorded in the data (e.g. index.json's schema_version). Same major:
    readable (minor/patch changes are additive). Other major: PipelineError naming both.
    """
    ours = parse_version(schema_version(name))[0]
    try:
        theirs = parse_version(found)[0]
    except PipelineError:
        raise PipelineError(f"unknown schema major version: {found!r} is not a semver version "
                            f"(schema {_name(name)!r})") from None
    if theirs != ours:
        raise PipelineError(f"unknown schema major version {theirs} for {_name(name)!r} (found {found}); "
                            f"this package reads major {ours} only - rebuild the data or use a matching "
                            f"hermes-shards version")


# ----------------------------------------------------------------------------------- JSON documents
def json_errors(obj: Any, schema: str | dict[str, Any]) -> list[str]:
    """Every place where `obj` violates the schema, as 'path: problem' strings (empty = valid)."""
    out: list[str] = []
    _check(obj, load(schema), "$", out)
    return out


def validate_json(obj: Any, schema: str | dict[str, Any]) -> None:
    """Raise SchemaError (listing the problems with their JSON paths) unless `obj` matches."""
    problems = json_errors(obj, schema)
    if problems:
        raise SchemaError(_name(schema), problems)


def _type_ok(value: Any, name: str) -> bool:
    if name not in JSON_TYPES:
        raise PipelineError(f"schema uses unsupported type {name!r}; supported: {sorted(JSON_TYPES)}")
    if isinstance(value, bool) and name in ("integer", "number"):
        return False
    if name == "integer" and isinstance(value, float):
        return value.is_integer()
    return isinstance(value, JSON_TYPES[name])


def _check(value: Any, node: dict[str, Any], path: str, out: list[str]) -> None:
    types = node.get("type")
    if types is not None:
        names = [types] if isinstance(types, str) else list(types)
        if not any(_type_ok(value, t) for t in names):
            out.append(f"{path}: expected {' or '.join(names)}, got {type(value).__name__}")
            return
    if "enum" in node and value not in node["enum"]:
        out.append(f"{path}: {value!r} not one of {node['enum']}")
    if "const" in node and value != node["const"]:
        out.append(f"{path}: {value!r} != {node['const']!r}")
    if "pattern" in node and isinstance(value, str) and not re.search(node["pattern"], value):
        out.append(f"{path}: {value!r} does not match {node['pattern']!r}")
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        if "minimum" in node and value < node["minimum"]:
            out.append(f"{path}: {value} < minimum {node['minimum']}")
        if "maximum" in node and value > node["maximum"]:
            out.append(f"{path}: {value} > maximum {node['maximum']}")
    if isinstance(value, dict):
        _check_object(value, node, path, out)
    if isinstance(value, (list, tuple)):
        _check_array(value, node, path, out)


def _check_object(value: dict[str, Any], node: dict[str, Any], path: str, out: list[str]) -> None:
    props = node.get("properties", {})
    for key in node.get("required", []):
        if key not in value:
            out.append(f"{path}: missing required property {key!r}")
    for key, sub in props.items():
        if key in value:
            _check(value[key], sub, f"{path}.{key}", out)
    extra = node.get("additionalProperties", True)
    for key in value:
        if key in props:
            continue
        if extra is False:
            out.append(f"{path}: unexpected property {key!r}")
        elif isinstance(extra, dict):
            _check(value[key], extra, f"{path}.{key}", out)


def _check_array(value: list[Any] | tuple[Any, ...], node: dict[str, Any], path: str, out: list[str]) -> None:
    if "minItems" in node and len(value) < node["minItems"]:
        out.append(f"{path}: {len(value)} items < minItems {node['minItems']}")
    if "maxItems" in node and len(value) > node["maxItems"]:
        out.append(f"{path}: {len(value)} items > maxItems {node['maxItems']}")
    items = node.get("items")
    if isinstance(items, dict):
        for i, item in enumerate(value):
            _check(item, items, f"{path}[{i}]", out)


# ------------------------------------------------------------------------------------ Arrow tables
def _columns(doc: dict[str, Any]) -> list[dict[str, Any]]:
    cols = doc.get("columns")
    if cols is None and "properties" in doc:      # a JSON-schema description of one row
        required = set(doc.get("required", []))
        return [{"name": k, "type": v.get("type", "any") if isinstance(v, dict) else v,
                 "required": k in required} for k, v in doc["properties"].items()]
    if isinstance(cols, dict):
        return [{"name": k, **(v if isinstance(v, dict) else {"type": v})} for k, v in cols.items()]
    if isinstance(cols, list):
        return [dict(c) for c in cols]
    raise PipelineError(f"schema {doc.get('name', '<inline>')!r} describes no table columns")


def _normal(type_str: str) -> str:
    """Arrow type string without child field names ("list<item: double>" -> "list<double>")."""
    s = re.sub(r"\b(item|element): ", "", type_str.replace("large_", ""))
    return s.replace(" not null", "").replace("string", "str").replace("utf8", "str")


def arrow_type_matches(arrow_type: Any, spec: str | list[str]) -> bool:
    import pyarrow as pa

    if isinstance(spec, list):
        return any(arrow_type_matches(arrow_type, s) for s in spec if s != "null")
    families = {
        "string": lambda t: pa.types.is_string(t) or pa.types.is_large_string(t),
        "integer": pa.types.is_integer, "number": lambda t: pa.types.is_integer(t) or pa.types.is_floating(t),
        "boolean": pa.types.is_boolean,
        "array": lambda t: pa.types.is_list(t) or pa.types.is_large_list(t) or pa.types.is_fixed_size_list(t),
        "object": pa.types.is_struct, "any": lambda t: True,
    }
    if spec in families:
        return bool(families[spec](arrow_type))
    return _normal(str(arrow_type)) == _normal(spec)


def table_errors(table: Any, schema: str | dict[str, Any]) -> list[str]:
    """Problems of a pyarrow.Table against a table schema: missing columns, types, nulls, extras."""
    doc = load(schema)
    out: list[str] = []
    names = set(table.column_names)
    known = set()
    for col in _columns(doc):
        name = col["name"]
        known.add(name)
        if name not in names:
            if col.get("required", True):
                out.append(f"missing column {name!r}")
            continue
        field = table.schema.field(name)
        if "type" in col and not arrow_type_matches(field.type, col["type"]):
            out.append(f"column {name!r}: type {field.type} does not match {col['type']}")
        if col.get("nullable", True) is False and table.column(name).null_count:
            out.append(f"column {name!r}: {table.column(name).null_count} nulls in a non-nullable column")
    if doc.get("additional_columns", True) is False:
        out.extend(f"unexpected column {n!r}" for n in sorted(names - known))
    return out


def validate_table(table: Any, schema_name: str | dict[str, Any]) -> None:
    """Raise SchemaError unless the pyarrow.Table has the schema's columns with matching types."""
    problems = table_errors(table, schema_name)
    if problems:
        raise SchemaError(_name(schema_name), problems)


__all__ = ["SchemaError", "load", "schema_version", "parse_version", "check_compatible", "json_errors",
           "validate_json", "table_errors", "validate_table", "arrow_type_matches"]
