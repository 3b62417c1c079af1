"""croissant.json: Croissant 1.0 structure (required fields of the spec) and every shard's sha256."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Any

import pytest

#: Required properties per Croissant 1.0 class (spec sections Dataset, FileObject, FileSet,
#: RecordSet, Field); mlcroissant cannot be installed here, so the test checks them itself.
REQUIRED = {
    "sc:Dataset": ("@context", "@type", "conformsTo", "name", "description", "license", "url"),
    "cr:FileObject": ("@id", "name", "contentUrl", "encodingFormat", "sha256"),
    "cr:FileSet": ("@id", "name", "containedIn", "encodingFormat", "includes"),
    "cr:RecordSet": ("@id", "name", "field"),
    "cr:Field": ("@id", "name", "dataType", "source"),
}
RECOMMENDED = ("creator", "version", "citeAs", "keywords")
CONTEXT_TERMS = {"cr": "http://mlcommons.org/croissant/", "sc": "https://schema.org/",
                 "@vocab": "https://schema.org/", "conformsTo": "dct:conformsTo"}


def structure_problems(doc: dict[str, Any]) -> list[str]:
    problems = [f"Dataset: missing {k}" for k in REQUIRED["sc:Dataset"] if not doc.get(k)]
    if doc.get("@type") != "sc:Dataset":
        problems.append("@type is not sc:Dataset")
    if doc.get("conformsTo") != "http://mlcommons.org/croissant/1.0":
        problems.append("conformsTo is not Croissant 1.0")
    ctx = doc.get("@context", {})
    problems += [f"@context: {k} != {v}" for k, v in CONTEXT_TERMS.items() if ctx.get(k) != v]
    ids = set()
    for node in doc.get("distribution", []):
        kind = node.get("@type")
        if kind not in ("cr:FileObject", "cr:FileSet"):
            problems.append(f"distribution node of type {kind}")
            continue
        problems += [f"{kind} {node.get('@id')}: missing {k}" for k in REQUIRED[kind] if not node.get(k)]
        ids.add(node.get("@id"))
    for node in doc.get("distribution", []):
        for ref in node.get("containedIn", []):
            if ref.get("@id") not in ids:
                problems.append(f"{node['@id']}: containedIn unknown {ref}")
    for rs in doc.get("recordSet", []):
        problems += [f"RecordSet: missing {k}" for k in REQUIRED["cr:RecordSet"] if not rs.get(k)]
        field_ids = {f.get("@id") for f in rs.get("field", [])}
        if "key" in rs and rs["key"]["@id"] not in field_ids:
            problems.append("RecordSet key is not one of its fields")
        for f in rs.get("field", []):
            problems += [f"Field {f.get('@id')}: missing {k}" for k in REQUIRED["cr:Field"] if not f.get(k)]
            src = f.get("source", {})
            ref = (src.get("fileSet") or src.get("fileObject") or {}).get("@id")
            if ref not in ids:
                problems.append(f"Field {f.get('@id')}: source {ref} not in distribution")
            if not src.get("extract"):
                problems.append(f"Field {f.get('@id')}: no extract")
    if not doc.get("recordSet"):
        problems.append("no recordSet")
    return problems


@pytest.fixture(scope="module", params=["keyframes", "sweeps"])
def doc_and_dir(request, fake_outputs, fake_build) -> tuple[dict[str, Any], Path]:
    set_dir = fake_build["split_dir"] / request.param
    assert fake_outputs["sets"][request.param]["croissant"] == f"{request.param}/croissant.json"
    return json.loads((set_dir / "croissant.json").read_text()), set_dir


def test_structure_has_the_required_fields(doc_and_dir) -> None:
    doc, _ = doc_and_dir
    assert structure_problems(doc) == []
    assert all(doc.get(k) for k in RECOMMENDED)
    assert "non-commercial" in doc["description"]
    assert "https://creativecommons.org/licenses/by-nc-sa/4.0/" in doc["license"]


def test_the_checker_catches_a_missing_field(doc_and_dir) -> None:
    doc, _ = doc_and_dir
    broken = json.loads(json.dumps(doc))
    del broken["distribution"][0]["sha256"]
    del broken["license"]
    broken["recordSet"][0]["field"][1]["source"] = {"fileSet": {"@id": "nope"}, "extract": {"fileProperty": "content"}}
    problems = structure_problems(broken)
    assert any("missing sha256" in p for p in problems)
    assert "Dataset: missing license" in problems
    assert any("source nope not in distribution" in p for p in problems)


def test_every_shard_is_listed_with_its_real_sha256(doc_and_dir) -> None:
    doc, set_dir = doc_and_dir
    files = {n["contentUrl"]: n for n in doc["distribution"] if n["@type"] == "cr:FileObject"}
    on_disk = sorted(p.name for p in set_dir.glob("*.tar"))
    assert sorted(files) == on_disk and on_disk
    for name in on_disk:
        data = (set_dir / name).read_bytes()
        assert files[name]["sha256"] == hashlib.sha256(data).hexdigest()
        assert files[name]["contentSize"] == f"{len(data)} B"
        assert files[name]["encodingFormat"] == "application/x-tar"


def test_fields_cover_every_member_and_the_key(doc_and_dir) -> None:
    import tarfile

    doc, set_dir = doc_and_dir
    with tarfile.open(sorted(set_dir.glob("*.tar"))[0]) as tar:
        members = {m.name.split(".", 1)[1] for m in tar.getmembers()}
    fields = {f["name"]: f for f in doc["recordSet"][0]["field"]}
    assert {m.replace(".", "_") for m in members} <= set(fields)
    assert fields["key"]["source"]["extract"] == {"fileProperty": "filename"}
    sets = {n["includes"] for n in doc["distribution"] if n["@type"] == "cr:FileSet"}
    assert sets == {f"*.{m}" for m in members}
    assert fields["cam_front_jpg"]["dataType"] == "sc:ImageObject"


def test_rehash_recomputes_from_the_files(fake_build, tmp_path) -> None:
    """With rehash=True a wrong sha256 in index.json does not reach croissant.json."""
    from pipeline.cards.croissant import file_objects

    set_dir = fake_build["split_dir"] / "sweeps"
    index = json.loads((set_dir / "index.json").read_text())
    index["shardlist"][0]["sha256"] = "0" * 64
    assert file_objects(set_dir, index)[0]["sha256"] == "0" * 64
    real = hashlib.sha256((set_dir / index["shardlist"][0]["url"]).read_bytes()).hexdigest()
    assert file_objects(set_dir, index, rehash=True)[0]["sha256"] == real
