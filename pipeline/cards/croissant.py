"""`croissant.json`: MLCommons Croissant 1.0 metadata (JSON-LD) of one shard set.

Describes every shard as a `cr:FileObject` (contentUrl relative to the set folder, sha256 from
index.json, which the shards stage computed from the written file), one `cr:FileSet` per sample
member contained in the shards, and a `cr:RecordSet` "samples" whose fields extract the members
(and a few meta.json values) of each sample.
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any

from pipeline.files import sha256_file

log = logging.getLogger(__name__)

CONFORMS_TO = "http://mlcommons.org/croissant/1.0"
CONTEXT: dict[str, Any] = {
    "@language": "en", "@vocab": "https://schema.org/", "sc": "https://schema.org/",
    "cr": "http://mlcommons.org/croissant/", "rai": "http://mlcommons.org/croissant/RAI/",
    "dct": "http://purl.org/dc/terms/", "citeAs": "cr:citeAs", "column": "cr:column",
    "conformsTo": "dct:conformsTo", "data": {"@id": "cr:data", "@type": "@json"},
    "dataType": {"@id": "cr:dataType", "@type": "@vocab"}, "examples": {"@id": "cr:examples", "@type": "@json"},
    "extract": "cr:extract", "field": "cr:field", "fileProperty": "cr:fileProperty",
    "fileObject": "cr:fileObject", "fileSet": "cr:fileSet", "format": "cr:format", "includes": "cr:includes",
    "isLiveDataset": "cr:isLiveDataset", "jsonPath": "cr:jsonPath", "key": "cr:key", "md5": "cr:md5",
    "parentField": "cr:parentField", "path": "cr:path", "recordSet": "cr:recordSet",
    "references": "cr:references", "regex": "cr:regex", "repeated": "cr:repeated", "replace": "cr:replace",
    "separator": "cr:separator", "source": "cr:source", "subField": "cr:subField", "transform": "cr:transform",
}
LICENSES = ["https://creativecommons.org/licenses/by-nc-sa/4.0/", "https://www.nuscenes.org/terms-of-use"]
#: No hosted copy of a build exists; the dataset url points at the upstream dataset it derives from.
DEFAULT_URL = "https://www.nuscenes.org/nuscenes"

ENCODINGS = {"jpg": "image/jpeg", "json": "application/json", "npz": "application/x-npz"}
DATATYPES = {"jpg": "sc:ImageObject", "json": "sc:Text", "npz": "sc:MediaObject"}
META_FIELDS: dict[str, tuple[tuple[str, str], ...]] = {
    "keyframes": (("token", "sc:Text"), ("scene_name", "sc:Text"), ("timestamp", "sc:Integer"),
                  ("frame_idx", "sc:Integer"), ("all_futures_valid", "sc:Boolean"), ("can_available", "sc:Boolean")),
    "sweeps": (("scene_name", "sc:Text"), ("timestamp", "sc:Integer")),
}


def file_objects(set_dir: Path, index: dict[str, Any], *, rehash: bool = False) -> list[dict[str, Any]]:
    """One cr:FileObject per shard; `rehash` recomputes sha256 from the files instead of index.json."""
    out = []
    for s in index.get("shardlist", []):
        sha = sha256_file(set_dir / s["url"]) if rehash or not s.get("sha256") else s["sha256"]
        out.append({"@type": "cr:FileObject", "@id": s["url"], "name": s["url"], "contentUrl": s["url"],
                    "contentSize": f"{int(s['size'])} B", "encodingFormat": "application/x-tar", "sha256": sha,
                    "description": f"WebDataset shard with {int(s['nsamples'])} samples"})
    return out


def _member_id(member: str) -> str:
    return f"member-{member.replace('.', '-')}"


def file_sets(members: list[str], shard_ids: list[str]) -> list[dict[str, Any]]:
    contained = [{"@id": i} for i in shard_ids]
    return [{"@type": "cr:FileSet", "@id": _member_id(m), "name": _member_id(m), "containedIn": contained,
             "encodingFormat": ENCODINGS.get(m.rsplit(".", 1)[-1], "application/octet-stream"),
             "includes": f"*.{m}", "description": f"the {m} member of every sample"} for m in members]


def record_set(set_name: str, members: list[str]) -> dict[str, Any]:
    anchor = "meta.json" if "meta.json" in members else members[0]
    fields: list[dict[str, Any]] = [{
        "@type": "cr:Field", "@id": "samples/key", "name": "key", "dataType": "sc:Text",
        "description": "sample key (keyframes: nuScenes sample token; sweeps: CAM_FRONT sample_data token)",
        "source": {"fileSet": {"@id": _member_id(anchor)}, "extract": {"fileProperty": "filename"},
                   "transform": {"regex": "^([^.]+)\\..*$"}},
    }]
    for m in members:
        name = m.replace(".", "_")
        fields.append({"@type": "cr:Field", "@id": f"samples/{name}", "name": name,
                       "dataType": DATATYPES.get(m.rsplit(".", 1)[-1], "sc:Text"),
                       "description": f"member {m} (bytes; see schemas/shard_{set_name}.json)",
                       "source": {"fileSet": {"@id": _member_id(m)}, "extract": {"fileProperty": "content"}}})
    if "meta.json" in members:
        for key, dtype in META_FIELDS.get(set_name, ()):
            fields.append({"@type": "cr:Field", "@id": f"samples/meta_{key}", "name": f"meta_{key}",
                           "dataType": dtype, "description": f"meta.json {key}",
                           "source": {"fileSet": {"@id": _member_id("meta.json")},
                                      "extract": {"jsonPath": f"$.{key}"}}})
    return {"@type": "cr:RecordSet", "@id": "samples", "name": "samples", "key": {"@id": "samples/key"},
            "description": f"one record per {set_name} sample", "field": fields}


def croissant(set_dir: Path, index: dict[str, Any], stats: dict[str, Any], *, version: str,
              url: str = DEFAULT_URL, rehash: bool = False) -> dict[str, Any]:
    """The Croissant document of one shard set (`stats` from `pipeline.cards.stats.measure`)."""
    from pipeline.cards.card import SOURCES

    set_name, split = stats["set"], stats["split"]
    members = sorted(stats["shards"]["member_bytes"])
    shards = file_objects(Path(set_dir), index, rehash=rehash)
    return {
        "@context": CONTEXT,
        "@type": "sc:Dataset",
        "conformsTo": CONFORMS_TO,
        "name": f"hermes-shards-{split}-{set_name}",
        "description": (f"WebDataset shards of the nuScenes {split} split ({set_name}) for HERMES++-style "
                        f"driving world models: {stats['shards']['samples']} samples in {len(shards)} shards. "
                        "Derived data: non-commercial use only (nuScenes Terms of Use, CC BY-NC-SA 4.0)."),
        "license": LICENSES,
        "url": url,
        "version": version,
        "citeAs": "\n\n".join(s.bibtex for s in SOURCES),
        "creator": {"@type": "sc:Organization", "name": "hermes-shards build"},
        "isBasedOn": [s.url for s in SOURCES],
        "keywords": ["autonomous driving", "nuScenes", "LiDAR", "world model", "WebDataset"],
        "distribution": shards + file_sets(members, [s["@id"] for s in shards]),
        "recordSet": [record_set(set_name, members)],
    }
