"""Synthetic language sources in the real on-disk formats (SOURCES.md), consistent with a dataroot.

`write_text_sources(dataroot, version, out, seed)` reads the dataroot's tables with plain json (no
pipeline code) and writes `out/{omnidrive,nuinteract,nuscenes_qa,drivelm}/` with every documented quirk:
- omnidrive: desc/keywords/conv per keyframe under `train/`, vqa for every 3rd keyframe, desc missing
  for every 5th keyframe, one file whose stem is not a sample token (`README_not_a_token.json`);
- nuinteract: one shard per scene; even scenes `gemini_caption` (CAM_* + FRONT/BACK halves), odd scenes
  `gpt_caption` (unprefixed camera keys, Cam_Front/Cam_Back halves, OVERALL); the 2nd keyframe of the
  first scene lacks its CAM_BACK_LEFT caption; a `token_name.json`;
- nuscenes_qa: `NuScenes_train_questions.json`, one duplicated question in the first keyframe, one
  record whose token is not in the dataset;
- drivelm: `v1_1_train_nus.json` for the first two scenes' first two keyframes, null fields, c-tags,
  image paths `../nuscenes/samples/...` taken from the tables.
Every caption names its view (`[CAM_FRONT] ...`), so a test can tell which views a text came from.
Deterministic for (tables, seed). Returns a summary with the expected counts.
"""

from __future__ import annotations

import hashlib
import json
import random
from collections import Counter
from pathlib import Path
from typing import Any

CAMS = ("CAM_FRONT", "CAM_FRONT_RIGHT", "CAM_FRONT_LEFT", "CAM_BACK", "CAM_BACK_LEFT", "CAM_BACK_RIGHT")
NUMBER_WORDS = ["zero", "one", "two", "three", "four", "five", "six", "seven", "eight", "nine", "ten"]


def _table(dataroot: Path, version: str, name: str) -> list[dict]:
    path = Path(dataroot) / version / f"{name}.json"
    return json.loads(path.read_text()) if path.exists() else []


def _dump(path: Path, obj: Any) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(obj, indent=1))


def _fake_token(text: str) -> str:
    return hashlib.md5(text.encode()).hexdigest()


def read_world(dataroot: Path, version: str) -> list[dict]:
    """Scenes in table order, each {token, name, samples: [{token, cams {ch: path}, objects Counter}]}."""
    samples = {s["token"]: s for s in _table(dataroot, version, "sample")}
    sensors = {s["token"]: s["channel"] for s in _table(dataroot, version, "sensor")}
    calib = {c["token"]: sensors.get(c["sensor_token"], "") for c in _table(dataroot, version, "calibrated_sensor")}
    cams: dict[str, dict[str, str]] = {}
    for sd in _table(dataroot, version, "sample_data"):
        ch = calib.get(sd["calibrated_sensor_token"], "")
        if sd.get("is_key_frame") and ch in CAMS:
            cams.setdefault(sd["sample_token"], {})[ch] = sd["filename"]
    cats = {c["token"]: c["name"] for c in _table(dataroot, version, "category")}
    inst = {i["token"]: _short(cats.get(i["category_token"], "object")) for i in _table(dataroot, version, "instance")}
    objects: dict[str, Counter] = {}
    for a in _table(dataroot, version, "sample_annotation"):
        objects.setdefault(a["sample_token"], Counter())[inst.get(a["instance_token"], "object")] += 1
    scenes = []
    for sc in _table(dataroot, version, "scene"):
        chain, tok = [], sc["first_sample_token"]
        while tok and tok in samples and len(chain) < 10_000:
            chain.append({"token": tok, "cams": cams.get(tok, {}), "objects": objects.get(tok, Counter())})
            tok = samples[tok]["next"]
        scenes.append({"token": sc["token"], "name": sc["name"], "samples": chain})
    return scenes


def _short(category: str) -> str:
    return "pedestrian" if category.startswith("human") else category.split(".")[-1]


def _objects_text(objects: Counter) -> str:
    if not objects:
        return "no annotated objects"
    return ", ".join(f"{NUMBER_WORDS[min(n, 10)]} {name}{'s' if n > 1 else ''}" for name, n in sorted(objects.items()))


def write_text_sources(dataroot: Path, version: str, out: Path, seed: int) -> dict:
    rng = random.Random(seed)
    scenes = read_world(Path(dataroot), version)
    out = Path(out)
    summary = {"omnidrive": _omnidrive(scenes, out / "omnidrive", rng),
               "nuinteract": _nuinteract(scenes, out / "nuinteract", rng),
               "nuscenes_qa": _nuscenes_qa(scenes, out / "nuscenes_qa", rng),
               "drivelm": _drivelm(scenes, out / "drivelm", rng)}
    summary["keyframes"] = sum(len(s["samples"]) for s in scenes)
    summary["scenes"] = len(scenes)
    return summary


def _omnidrive(scenes: list[dict], root: Path, rng: random.Random) -> dict:
    n = {"records": 0, "quarantined": 0, "keyframes": 0, "missing_desc": []}
    i = 0
    for sc in scenes:
        for s in sc["samples"]:
            tok, objs = s["token"], _objects_text(s["objects"])
            speed = rng.choice(["slowly", "at a steady speed", "fast"])
            if i % 5 != 4:
                _dump(root / "desc/train" / f"{tok}.json",
                      {"description": f"The ego car drives {speed} in {sc['name']}; around it: {objs}.",
                       "action": f"- Keep the lane.\n- Drive {speed}."})
                n["records"] += 2
            else:
                n["missing_desc"].append(tok)
            _dump(root / "keywords/train" / f"{tok}.json", f"Keep lane, drive {speed}.")
            conv = [{"question": "What objects are around the ego car?", "answer": f"There are {objs}."},
                    {"question": "Is it safe to keep going?", "answer": rng.choice(["Yes.", "Yes, with care."])}]
            _dump(root / "conv/train" / f"{tok}.json", conv)
            n["records"] += 1 + len(conv)
            if i % 3 == 0:
                vqa = [{"question": f"Is the trajectory [PT, (+{k}.00, +0.10), (+{k + 1}.00, +0.20)] safe?",
                        "answer": "Yes."} for k in range(4)]
                _dump(root / "vqa/val" / f"{tok}.json", vqa)
                n["records"] += len(vqa)
            n["keyframes"] += 1
            i += 1
    _dump(root / "desc/train" / "README_not_a_token.json", {"description": "stray", "action": "- none"})
    n["quarantined"] += 1
    return n


def view_caption(view: str, sample: dict, scene_name: str) -> str:
    return f"[{view}] In {scene_name} the {view.lower()} view shows {_objects_text(sample['objects'])}."


def _nuinteract(scenes: list[dict], root: Path, rng: random.Random) -> dict:
    n = {"records": 0, "quarantined": 0, "keyframes": 0, "missing_view": {}, "fields": {}}
    shard_dir = root / "all_caption_public"
    names = {}
    for si, sc in enumerate(scenes):
        frames = []
        for fi, s in enumerate(sc["samples"]):
            gemini = si % 2 == 0
            caps = {cam: view_caption(cam, s, sc["name"]) for cam in CAMS}
            if si == 0 and fi == 1:
                del caps["CAM_BACK_LEFT"]
                n["missing_view"][s["token"]] = "CAM_BACK_LEFT"
            front = f"[FRONT] Ahead: {_objects_text(s['objects'])}. "
            back = f"[BACK] Behind: {rng.choice(['a quiet road', 'a following car'])}."
            if gemini:
                caption = {**caps, "FRONT": front, "BACK": back}
                field = "gemini_caption"
            else:
                caption = {cam[4:]: text for cam, text in caps.items()}
                caption.update({"Cam_Front": front, "Cam_Back": back, "OVERALL": front + back})
                field = "gpt_caption"
            frames.append({"token": s["token"], "prev": "", "next": "", "frame_idx": fi,
                           "scene_token": sc["token"], "cam_path": s["cams"], "gpt_prompt": "Describe.",
                           field: caption})
            n["records"] += len(caption)
            n["keyframes"] += 1
            n["fields"][s["token"]] = field
        _dump(shard_dir / f"{sc['token']}.json", frames)
        names[sc["token"]] = sc["name"]
    _dump(shard_dir / "token_name.json", names)
    return n


def _nuscenes_qa(scenes: list[dict], root: Path, rng: random.Random) -> dict:
    questions, n = [], {"records": 0, "quarantined": 0, "keyframes": 0, "duplicates": 1, "unknown_tokens": 1}
    for sc in scenes:
        for s in sc["samples"]:
            cars = s["objects"].get("car", 0)
            qs = [("How many cars are there?", str(min(cars, 10)), 0, "count"),
                  ("Are there any pedestrians?", "yes" if s["objects"].get("pedestrian") else "no", 0, "exist"),
                  ("What is the object in front of the ego car?", rng.choice(["car", "truck", "barrier"]), 1, "object")]
            if not questions:
                qs.append(qs[0])                     # the documented exact duplicate within one keyframe
            for q, a, hop, tt in qs:
                questions.append({"split": "train", "sample_token": s["token"], "question": q, "answer": a,
                                  "num_hop": hop, "template_type": tt})
            n["keyframes"] += 1
    questions.append({"split": "train", "sample_token": _fake_token("not in the dataset"),
                      "question": "Is there a bus?", "answer": "no", "num_hop": 0, "template_type": "exist"})
    n["records"] = len(questions)
    _dump(root / "NuScenes_train_questions.json", {"info": {"split": "train", "version": "1.0"},
                                                    "questions": questions})
    return n


def _drivelm(scenes: list[dict], root: Path, rng: random.Random) -> dict:
    data, n = {}, {"records": 0, "quarantined": 0, "keyframes": 0, "qa": Counter()}
    for sc in scenes[:2]:
        frames = {}
        for s in sc["samples"][:2]:
            tag = f"<c1,CAM_FRONT,{rng.randint(100, 1500)}.0,{rng.randint(300, 800)}.0>"
            qa = {"perception": [_qa("What are the important objects in the current scene?",
                                     f"There is a car to the front. The ID is {tag}."),
                                 _qa(f"What is the status of {tag}?", "Moving."),
                                 _qa(f"What's your comment on {tag}?", "It is far away.")],
                  "prediction": [_qa(f"Will {tag} be in the moving direction of the ego vehicle?", "Yes."),
                                 _qa("Is any object crossing?", "No.")],
                  "planning": [_qa(f"What actions could the ego vehicle take based on {tag}?", "Keep going."),
                               _qa("What is the safe action?", "Keep going."),
                               _qa("What is the dangerous action?", "Turn left.")],
                  "behavior": [_qa("Predict the behavior of the ego vehicle.", "The ego vehicle is going straight.")]}
            frames[s["token"]] = {
                "key_object_infos": {tag: {"Category": "Vehicle", "Status": None, "Visual_description": "White car.",
                                           "2d_bbox": [100.0, 300.0, 200.0, 400.0]}},
                "QA": qa,
                "image_paths": {cam: f"../nuscenes/{p}" for cam, p in sorted(s["cams"].items())}}
            for cat, items in qa.items():
                n["qa"][cat] += len(items)
            n["records"] += 1 + 1 + sum(len(v) for v in qa.values())
            n["keyframes"] += 1
        data[sc["token"]] = {"scene_description": f"The ego vehicle drives through {sc['name']}.", "key_frames": frames}
    n["qa"] = dict(n["qa"])
    _dump(root / "v1_1_train_nus.json", data)
    return n


def _qa(q: str, a: str) -> dict:
    return {"Q": q, "A": a, "C": None, "con_up": None, "con_down": None, "cluster": None, "layer": None}


def write_minimal_tables(dataroot: Path, version: str, *, scenes: int = 3, keyframes: int = 4, seed: int = 0) -> dict:
    """Just enough plain tables (scene, sample, sample_data, sensor, calibrated_sensor, instance,
    category, sample_annotation) for the text sources alone; NOT a devkit-loadable dataroot."""
    rng = random.Random(seed)
    tok = lambda *parts: _fake_token("/".join(map(str, (seed,) + parts)))  # noqa: E731
    sensor = [{"token": tok("sensor", c), "channel": c, "modality": "camera"} for c in CAMS]
    calib = [{"token": tok("calib", c), "sensor_token": tok("sensor", c)} for c in CAMS]
    category = [{"token": tok("cat", c), "name": c} for c in ("vehicle.car", "human.pedestrian.adult")]
    tables: dict[str, list] = {"scene": [], "sample": [], "sample_data": [], "instance": [], "sample_annotation": []}
    for si in range(scenes):
        toks = [tok("sample", si, k) for k in range(keyframes)]
        tables["scene"].append({"token": tok("scene", si), "name": f"scene-{si + 1:04d}", "nbr_samples": keyframes,
                                "first_sample_token": toks[0], "last_sample_token": toks[-1]})
        for k, t in enumerate(toks):
            tables["sample"].append({"token": t, "scene_token": tok("scene", si), "timestamp": 10**15 + k * 500_000,
                                     "prev": toks[k - 1] if k else "", "next": toks[k + 1] if k + 1 < keyframes else ""})
            for c in CAMS:
                tables["sample_data"].append({"token": tok("sd", t, c), "sample_token": t, "is_key_frame": True,
                                              "calibrated_sensor_token": tok("calib", c),
                                              "filename": f"samples/{c}/syn__{c}__{10**15 + k * 500_000}.jpg"})
            for j in range(rng.randint(0, 3)):
                cat = category[j % 2]["token"]
                tables["instance"].append({"token": tok("inst", t, j), "category_token": cat})
                tables["sample_annotation"].append({"token": tok("ann", t, j), "sample_token": t,
                                                    "instance_token": tok("inst", t, j)})
    tables.update({"sensor": sensor, "calibrated_sensor": calib, "category": category})
    for name, rows in tables.items():
        _dump(Path(dataroot) / version / f"{name}.json", rows)
    return {"scenes": [s["name"] for s in tables["scene"]], "samples": [s["token"] for s in tables["sample"]]}
