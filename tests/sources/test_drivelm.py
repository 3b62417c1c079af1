import json
import shutil
from collections import Counter

import pytest

from pipeline.errors import DataError, Quarantine
from pipeline.schema import json_errors
from pipeline.sources.drivelm import read_drivelm


def test_real_train_sample(real_root):
    q = Quarantine("text", "strict")
    recs = list(read_drivelm(real_root / "drivelm", q, files=["train_sample.json"]))
    qa = [r for r in recs if r.kind == "graph_qa"]
    assert len({r.meta["scene_token"] for r in recs}) == 2
    assert len({r.sample_token for r in qa}) == 9
    assert len(qa) == 790
    assert Counter(r.meta["category"] for r in qa) == {"perception": 337, "prediction": 271, "planning": 173,
                                                       "behavior": 9}
    raw = json.loads((real_root / "drivelm" / "train_sample.json").read_text())
    for r in qa:   # every QA has its keyframe and category, and its text is the raw one
        item = raw[r.meta["scene_token"]]["key_frames"][r.sample_token]["QA"][r.meta["category"]][r.meta["index"]]
        assert (r.question, r.answer) == (item["Q"], item["A"])
    assert sum(r.kind == "scene_description" for r in recs) == 9
    assert all(not json_errors(r.to_dict(), "text_record") for r in recs)
    assert any(r.meta["c_tags"] for r in qa)


def test_real_image_paths_point_at_the_shipped_images(real_root):
    recs = list(read_drivelm(real_root / "drivelm", Quarantine("text", "strict"), files=["train_sample.json"]))
    desc = [r for r in recs if r.kind == "scene_description"]
    for r in desc:
        assert len(r.meta["image_paths"]) == 6
        for cam, rel in r.meta["image_paths"].items():
            assert rel.startswith(f"samples/{cam}/")
            assert (real_root / "drivelm" / "nuscenes" / rel).is_file()


def test_real_challenge_format(real_root):
    recs = list(read_drivelm(real_root / "drivelm", Quarantine("text", "strict"), files=["test_eval.json"]))
    assert recs and all(r.kind == "graph_qa" for r in recs)
    assert all(isinstance(r.meta["tag"], list) and r.meta["tag"] for r in recs)
    assert any("Please select the correct answer" in r.question for r in recs)
    assert len({r.sample_token for r in recs}) == 9


def test_image_path_disagreeing_with_tables_is_quarantined(real_root, tmp_path):
    shutil.copy(real_root / "drivelm" / "train_sample.json", tmp_path)
    raw = json.loads((tmp_path / "train_sample.json").read_text())
    scene = next(iter(raw.values()))
    token, frame = next(iter(scene["key_frames"].items()))
    tables = {token: {cam: "samples/" + p.split("/samples/")[1] for cam, p in frame["image_paths"].items()}}
    tables[token]["CAM_FRONT"] = "samples/CAM_FRONT/other.jpg"
    q = Quarantine("text", "quarantine")
    recs = list(read_drivelm(tmp_path, q, image_paths=tables))
    assert token not in {r.sample_token for r in recs}
    assert len({r.sample_token for r in recs}) == 8
    assert [(r.reason, r.record, r.field) for r in q.records] == [
        ("image path disagrees with the nuScenes tables", token, "image_paths.CAM_FRONT")]
    with pytest.raises(DataError, match="disagrees with the nuScenes tables"):
        list(read_drivelm(tmp_path, Quarantine("text", "strict"), image_paths=tables))


def test_synthetic_drivelm_quirks(tw):
    recs = list(read_drivelm(tw["text"] / "drivelm", Quarantine("text", "strict")))
    qa = [r for r in recs if r.kind == "graph_qa"]
    assert Counter(r.meta["category"] for r in qa) == tw["summary"]["drivelm"]["qa"]
    obj = [r for r in recs if r.kind == "key_object"]
    assert obj and all(r.meta["status"] is None for r in obj)          # null Status kept as null
    assert all("extra" not in r.meta for r in qa)                        # the always-null fields are dropped
    raw = json.loads((tw["text"] / "drivelm" / "v1_1_train_nus.json").read_text())
    frame = next(iter(next(iter(raw.values()))["key_frames"].values()))
    assert all(p.startswith("../nuscenes/samples/") for p in frame["image_paths"].values())
