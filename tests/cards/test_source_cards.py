"""The packaged source cards and the card template."""

from __future__ import annotations

import re
from string import Template

import pytest

from pipeline.resources import card_template, source_card

SECTIONS = ("## What it is", "## Directory tree after download", "## How to obtain it",
            "## License and citation", "## Fields the pipeline reads", "## Known quirks")
LICENSE_WORDS = {"nuscenes": "CC BY-NC-SA 4.0", "omnidrive": "non-commercial", "nuinteract": "license",
                 "nuscenes_qa": "MIT", "drivelm": "CC BY-NC-SA 4.0"}


@pytest.mark.parametrize("name", sorted(LICENSE_WORDS))
def test_source_card_has_every_section_and_its_license(name) -> None:
    text = source_card(name)
    for section in SECTIONS:
        assert section in text, (name, section)
    license_part = text.split("## License and citation", 1)[1].split("##", 1)[0]
    assert LICENSE_WORDS[name] in license_part
    assert re.search(r"(19|20)\d\d", license_part), "a citation with a year"


def test_template_has_the_datasheet_sections_and_no_stray_dollar() -> None:
    text = card_template("card.md")
    template = Template(text)
    assert template.is_valid(), "an unescaped $ in the template (write $$ for a literal dollar)"
    assert {"front_matter", "composition", "stages", "options", "accounting", "sources", "loading"} <= set(
        template.get_identifiers())
    for section in ("## Motivation", "## Composition", "## Collection and derivation process",
                    "## Accounting of bad input", "## Sources, versions, licenses and citations",
                    "## Known limitations", "## How to load it", "## Maintenance"):
        assert section in text
