import hashlib
from pathlib import Path

from pipeline.synthetic.text import write_minimal_tables, write_text_sources


def _digest(root: Path) -> str:
    h = hashlib.sha256()
    for p in sorted(root.rglob("*")):
        if p.is_file():
            h.update(str(p.relative_to(root)).encode() + p.read_bytes())
    return h.hexdigest()


def test_deterministic_and_seed_sensitive(tmp_path):
    write_minimal_tables(tmp_path / "nus", "v1.0-mini", scenes=2, keyframes=3)
    a = write_text_sources(tmp_path / "nus", "v1.0-mini", tmp_path / "a", 1)
    b = write_text_sources(tmp_path / "nus", "v1.0-mini", tmp_path / "b", 1)
    write_text_sources(tmp_path / "nus", "v1.0-mini", tmp_path / "c", 2)
    assert a == b and _digest(tmp_path / "a") == _digest(tmp_path / "b")
    assert _digest(tmp_path / "a") != _digest(tmp_path / "c")


def test_mentions_annotated_object_counts(tw):
    from pipeline.errors import Quarantine
    from pipeline.sources.nuscenes_qa import read_nuscenes_qa

    cars = {s["token"]: s["objects"].get("car", 0) for sc in tw["world"] for s in sc["samples"]}
    recs = [r for r in read_nuscenes_qa(tw["text"] / "nuscenes_qa", Quarantine("text", "quarantine"))
            if r.question == "How many cars are there?"]
    assert recs and all(r.answer == str(cars[r.sample_token]) for r in recs)


def test_on_the_real_one_keyframe_dataroot(real_root, tmp_path):
    s = write_text_sources(real_root / "nuscenes", "v1.0-mini", tmp_path, 0)
    assert s["keyframes"] == 1 and s["scenes"] == 1
    assert (tmp_path / "omnidrive/desc/train/ca9a282c9e77460f8360f564131a8af5.json").is_file()
    assert s["drivelm"]["keyframes"] == 1
