"""Package data (schemas/, jobs/, data_cards/) is found installed and from a source checkout."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

from pipeline.resources import SOURCE_FOLDERS, _folder

ROOT = Path(__file__).resolve().parents[1]


def test_every_package_data_folder_resolves_to_the_repository_content():
    for package, folder in SOURCE_FOLDERS.items():
        found = _folder(package)
        assert sorted(p.name for p in found.glob("*.*") if p.suffix in (".json", ".md", ".yaml")) == sorted(
            p.name for p in (ROOT / folder).glob("*.*") if p.suffix in (".json", ".md", ".yaml")), package


def test_pyproject_maps_the_same_folders():
    text = (ROOT / "pyproject.toml").read_text()
    for package, folder in SOURCE_FOLDERS.items():
        assert f'"{package}" = "{folder}"' in text, package


def test_schemas_load_from_another_working_directory(tmp_path):
    code = "from pipeline.resources import load_schema; print(load_schema('index_keyframes')['version'])"
    proc = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip().count(".") == 2
