"""pipeline.schema: the JSON-schema subset, table validation, and semver major checks."""

from __future__ import annotations

import pyarrow as pa
import pytest

from pipeline import schema
from pipeline.errors import PipelineError

DOC = {
    "name": "demo", "version": "2.3.1", "type": "object", "required": ["id", "tags"],
    "properties": {
        "id": {"type": "integer", "minimum": 0},
        "kind": {"enum": ["a", "b"]},
        "tags": {"type": "array", "items": {"type": "string"}, "maxItems": 3},
        "nested": {"type": "object", "required": ["x"], "additionalProperties": False,
                   "properties": {"x": {"type": ["number", "null"]}}},
        "hex": {"type": "string", "pattern": "^[0-9a-f]+$"},
        "fixed": {"const": 1},
    },
}


def test_valid_document_has_no_errors() -> None:
    obj = {"id": 3, "kind": "a", "tags": ["t"], "nested": {"x": None}, "hex": "ab12", "fixed": 1}
    assert schema.json_errors(obj, DOC) == []
    schema.validate_json(obj, DOC)


@pytest.mark.parametrize("obj, path_and_problem", [
    ({"tags": []}, "$: missing required property 'id'"),
    ({"id": "3", "tags": []}, "$.id: expected integer, got str"),
    ({"id": True, "tags": []}, "$.id: expected integer, got bool"),
    ({"id": -1, "tags": []}, "$.id: -1 < minimum 0"),
    ({"id": 1, "tags": [1]}, "$.tags[0]: expected string, got int"),
    ({"id": 1, "tags": ["a", "b", "c", "d"]}, "$.tags: 4 items > maxItems 3"),
    ({"id": 1, "tags": [], "kind": "c"}, "$.kind: 'c' not one of ['a', 'b']"),
    ({"id": 1, "tags": [], "nested": {"x": 1, "y": 2}}, "$.nested: unexpected property 'y'"),
    ({"id": 1, "tags": [], "nested": {"x": "s"}}, "$.nested.x: expected number or null, got str"),
    ({"id": 1, "tags": [], "nested": {}}, "$.nested: missing required property 'x'"),
    ({"id": 1, "tags": [], "hex": "XYZ"}, "$.hex: 'XYZ' does not match '^[0-9a-f]+$'"),
    ({"id": 1, "tags": [], "fixed": 2}, "$.fixed: 2 != 1"),
])
def test_each_violation_is_reported_with_its_path(obj, path_and_problem) -> None:
    assert path_and_problem in schema.json_errors(obj, DOC)
    with pytest.raises(schema.SchemaError, match="demo"):
        schema.validate_json(obj, DOC)


def test_integral_float_counts_as_integer_but_fraction_does_not() -> None:
    assert schema.json_errors({"id": 2.0, "tags": []}, DOC) == []
    assert schema.json_errors({"id": 2.5, "tags": []}, DOC) == ["$.id: expected integer, got float"]


def test_unsupported_type_name_is_a_schema_bug() -> None:
    with pytest.raises(PipelineError, match="unsupported type"):
        schema.json_errors(1, {"type": "int"})


def test_packaged_schema_version_and_major_check() -> None:
    version = schema.schema_version("build_info")
    major = schema.parse_version(version)[0]
    schema.check_compatible(f"{major}.99.0", "build_info")           # any minor of a known major
    with pytest.raises(PipelineError, match="unknown schema major version"):
        schema.check_compatible(f"{major + 1}.0.0", "build_info")
    with pytest.raises(PipelineError, match="unknown schema major version"):
        schema.check_compatible("one", "build_info")
    assert schema.schema_version(DOC) == "2.3.1"
    with pytest.raises(PipelineError, match="no schema named"):
        schema.schema_version("no_such_schema_here")


def test_bad_version_strings_are_refused() -> None:
    with pytest.raises(PipelineError, match="MAJOR.MINOR.PATCH"):
        schema.schema_version({"version": "1.0"})


TABLE_SCHEMA = {"name": "t", "version": "1.0.0", "columns": [
    {"name": "token", "type": "string", "nullable": False},
    {"name": "ts", "type": "int64"},
    {"name": "xyz", "type": "list<double>"},
    {"name": "cam", "type": "object"},
    {"name": "opt", "type": "boolean", "required": False},
]}


def _table(**over) -> pa.Table:
    cols = {"token": pa.array(["a", "b"]), "ts": pa.array([1, 2], pa.int64()),
            "xyz": pa.array([[1.0], [2.0, 3.0]], pa.list_(pa.float64())),
            "cam": pa.array([{"k": 1}, {"k": 2}])}
    cols.update(over)
    return pa.table(cols)


def test_table_matching_its_schema_passes() -> None:
    assert schema.table_errors(_table(), TABLE_SCHEMA) == []
    schema.validate_table(_table(), TABLE_SCHEMA)


def test_list_child_names_do_not_matter() -> None:
    t = pa.list_(pa.field("element", pa.float64()))
    assert schema.arrow_type_matches(t, "list<item: double>")
    assert not schema.arrow_type_matches(pa.list_(pa.float32()), "list<double>")


@pytest.mark.parametrize("over, problem", [
    ({"ts": pa.array([1, 2], pa.int32())}, "column 'ts': type int32 does not match int64"),
    ({"token": pa.array(["a", None])}, "column 'token': 1 nulls in a non-nullable column"),
    ({"xyz": pa.array([["a"], ["b"]])}, "does not match list<double>"),
])
def test_table_violations_are_named(over, problem) -> None:
    errors = schema.table_errors(_table(**over), TABLE_SCHEMA)
    assert any(problem in e for e in errors), errors
    with pytest.raises(schema.SchemaError):
        schema.validate_table(_table(**over), TABLE_SCHEMA)


def test_missing_and_extra_columns() -> None:
    t = _table().drop_columns(["ts"])
    assert "missing column 'ts'" in schema.table_errors(t, TABLE_SCHEMA)
    strict = dict(TABLE_SCHEMA, additional_columns=False)
    assert "unexpected column 'more'" in schema.table_errors(_table(more=pa.array([1, 2])), strict)
    assert schema.table_errors(_table(more=pa.array([1, 2])), TABLE_SCHEMA) == []


def test_every_packaged_schema_has_a_semver_version() -> None:
    from pipeline import schema
    from pipeline.resources import schema_path

    names = sorted(p.stem for p in schema_path("x").parent.glob("*.json"))
    assert "build_info" in names
    for name in names:
        schema.parse_version(schema.schema_version(name))
