from collections import Counter

from pipeline.constants import CAMERAS
from pipeline.errors import Quarantine
from pipeline.sources.nuinteract import read_nuinteract, view_of_key


def test_both_spellings_missing_view_and_token_name_skipped(tw):
    q = Quarantine("text", "strict")
    recs = list(read_nuinteract(tw["text"] / "nuinteract", q))
    s = tw["summary"]["nuinteract"]
    assert len(recs) == s["records"] and not q.records
    assert all(r.file != "all_caption_public/token_name.json" for r in recs)
    fields = Counter(r.meta["caption_field"] for r in recs)
    assert set(fields) == {"gemini_caption", "gpt_caption"}
    views: dict = {}
    for r in recs:
        views.setdefault(r.sample_token, set()).add(r.view)
    (token, missing), = s["missing_view"].items()
    assert missing not in views[token] and set(CAMERAS) - {missing} <= views[token]
    for t, vs in views.items():
        assert {"FRONT", "BACK"} <= vs
        if t != token:
            assert set(CAMERAS) <= vs
    # every per-camera caption names its own view (the unprefixed keys mapped correctly)
    assert all(r.answer.startswith(f"[{r.view}]") for r in recs if r.view in CAMERAS)
    assert any(r.view == "OVERALL" for r in recs)


def test_key_rule():
    assert view_of_key("CAM_BACK", False) == "CAM_BACK"
    assert view_of_key("BACK_LEFT", False) == "CAM_BACK_LEFT"
    assert view_of_key("FRONT", False) == "FRONT"            # the half caption
    assert view_of_key("FRONT", True) == "CAM_FRONT"          # halves spelled Cam_Front: FRONT is the camera
    assert view_of_key("Cam_Back", True) == "BACK"
    assert view_of_key("OVERALL", False) == "OVERALL"
    assert view_of_key("LEFT", False) is None
