"""Fixtures of the source-reader tests: a synthetic text world (plain tables + the four sources)."""

from __future__ import annotations


import pytest

from tests.sources.textworld import make_text_world


@pytest.fixture(scope="module")
def tw(tmp_path_factory: pytest.TempPathFactory) -> dict:
    return make_text_world(tmp_path_factory.mktemp("textworld"))
