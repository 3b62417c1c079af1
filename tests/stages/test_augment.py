"""Stage `augment`: 7 masked-caption examples per fully captioned keyframe, skips counted by reason."""

from __future__ import annotations

import pytest

from pipeline.configs import AugmentConfig
from pipeline.constants import CAMERAS
from pipeline.conversation import caption_views
from pipeline.stages.augment import load_masked, masked_examples
from pipeline.stages.text import load_text
from tests.sources.textworld import make_text_world, run_stage_inline


@pytest.fixture(scope="module")
def augmented(tmp_path_factory):
    tw = make_text_world(tmp_path_factory.mktemp("tw"))
    run_stage_inline(tw["ctx"], "text")
    report, _ = run_stage_inline(tw["ctx"], "augment")
    return tw, report


def _all(ctx, fn):
    out = {}
    for pid in ("p000", "p001"):
        out.update(fn(ctx, pid))
    return out


def test_seven_per_full_keyframe_and_skips_counted(augmented):
    tw, report = augmented
    masked = _all(tw["ctx"], load_masked)
    (partial, missing), = tw["summary"]["nuinteract"]["missing_view"].items()
    for token, examples in masked.items():
        ks = [e["masked_cam"] for e in examples]
        if token == partial:
            assert ks == [-1, CAMERAS.index(missing)]     # only the example with the missing view masked is defined
        else:
            assert ks == [-1, 0, 1, 2, 3, 4, 5]
    assert report["examples"] == sum(len(v) for v in masked.values()) == 7 * (len(masked) - 1) + 2
    assert report["skipped"] == {"no_surround_caption": 0, "unmasked_view_missing": 5}
    assert report["keyframes_complete"] == len(masked) - 1
    assert report["keyframes_with_captions"] + report["keyframes_without_captions"] == report["keyframes"]


def test_masked_caption_never_contains_the_masked_view(augmented):
    tw, _ = augmented
    text = _all(tw["ctx"], load_text)
    for token, examples in _all(tw["ctx"], load_masked).items():
        views = caption_views(text[token])
        for e in examples:
            if e["masked_cam"] >= 0:
                cam = CAMERAS[e["masked_cam"]]
                assert e["masked_view"] == cam
                assert cam not in views or views[cam] not in e["answer"]
                assert all(views[c] in e["answer"] for c in CAMERAS if c != cam)
                assert e["views"] == [c for c in CAMERAS if c != cam]


def test_surround_example_uses_overall_else_front_plus_back(augmented):
    tw, _ = augmented
    text = _all(tw["ctx"], load_text)
    for token, examples in _all(tw["ctx"], load_masked).items():
        views = caption_views(text[token])
        surround = examples[0]
        assert surround["masked_cam"] == -1
        expected = views["OVERALL"] if "OVERALL" in views else views["FRONT"] + views["BACK"]
        assert surround["answer"] == expected


def test_options_camera_order_and_stitch():
    views = {c: f"<{c}>" for c in CAMERAS} | {"FRONT": "f", "BACK": "b"}
    order = tuple(reversed(CAMERAS))
    ex, skipped = masked_examples("t" * 32, views, AugmentConfig(camera_order=order, stitch_separator=" | ",
                                                                 stitch_with_view_names=True))
    assert not skipped
    k0 = ex[1]
    assert k0["masked_cam"] == 0 and k0["masked_view"] == order[0]
    assert k0["answer"] == " | ".join(f"{c}: <{c}>" for c in order[1:])


def test_no_surround_caption_is_skipped_with_reason():
    views = {c: f"<{c}>" for c in CAMERAS} | {"FRONT": "f"}
    ex, skipped = masked_examples("t" * 32, views, AugmentConfig())
    assert [e["masked_cam"] for e in ex] == [0, 1, 2, 3, 4, 5] and skipped == {"no_surround_caption": 1}
