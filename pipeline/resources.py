"""Files shipped as package data: schemas/, jobs/, data_cards/ (importlib.resources)."""

from __future__ import annotations

import json
from functools import lru_cache
from importlib import resources
from pathlib import Path
from typing import Any

from pipeline.errors import PipelineError


#: package-data packages and the top-level folders they are built from (pyproject's package-dir)
SOURCE_FOLDERS: dict[str, str] = {
    "pipeline.schemas": "schemas", "pipeline.jobs": "jobs", "pipeline.jobs.clusters": "jobs/clusters",
    "pipeline.data_cards": "data_cards", "pipeline.data_cards.sources": "data_cards/sources",
    "pipeline.data_cards.templates": "data_cards/templates",
}


def _folder(package: str) -> Path:
    """The folder of a package-data package: installed (importlib.resources), or, when `pipeline` is
    imported from a source checkout (e.g. pytest run in the repository), the top-level folder."""
    try:
        return Path(str(resources.files(package)))
    except ModuleNotFoundError:
        import pipeline

        source = Path(pipeline.__file__).resolve().parents[1] / SOURCE_FOLDERS[package]
        if not source.is_dir():
            raise PipelineError(f"package data {package} not found (neither installed nor at {source})") from None
        return source


def schema_path(name: str) -> Path:
    return _folder("pipeline.schemas") / f"{name}.json"


@lru_cache(maxsize=None)
def load_schema(name: str) -> dict[str, Any]:
    path = schema_path(name)
    if not path.exists():
        raise PipelineError(f"no schema named {name!r} in {path.parent}")
    return json.loads(path.read_text())


def job_path(name: str) -> Path:
    path = _folder("pipeline.jobs") / f"{name}.yaml"
    if not path.exists():
        known = sorted(p.stem for p in _folder("pipeline.jobs").glob("*.yaml"))
        raise PipelineError(f"unknown job {name!r}; known jobs: {', '.join(known)}")
    return path


def card_template(name: str) -> str:
    return (_folder("pipeline.data_cards.templates") / name).read_text()


def source_card(name: str) -> str:
    return (_folder("pipeline.data_cards.sources") / f"{name}.md").read_text()
