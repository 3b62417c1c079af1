"""The data card (`OUT/<split>/<set>/README.md`): Hugging Face YAML front matter plus sections in
the spirit of Datasheets for Datasets, filled from `pipeline.cards.stats.measure(...)`.

Every number in the card comes from the measured statistics; the prose lives in the template
`data_cards/templates/card.md` (`string.Template`, `$name` placeholders).
"""

from __future__ import annotations

import dataclasses
import json
import logging
from string import Template
from typing import Any, Iterable, Sequence

import yaml

from pipeline.configs import PAPER_ROI, AugmentConfig, PosesConfig, ShardsConfig, TargetsConfig

log = logging.getLogger(__name__)

TEMPLATE = "card.md"


@dataclasses.dataclass(frozen=True)
class SourceInfo:
    """What the card says about one input source."""

    name: str
    pretty: str
    version: str
    license: str
    url: str
    citation: str
    bibtex: str

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "SourceInfo":
        return cls(**d)


SOURCES: tuple[SourceInfo, ...] = (
    SourceInfo("nuscenes", "nuScenes", "v1.0 (devkit 1.2.0)", "CC BY-NC-SA 4.0 + nuScenes Terms of Use",
               "https://www.nuscenes.org/nuscenes",
               "Caesar et al., nuScenes: A multimodal dataset for autonomous driving, CVPR 2020.",
               "@inproceedings{caesar2020nuscenes,\n  title={nuScenes: A multimodal dataset for autonomous driving},\n"
               "  author={Caesar, Holger and others},\n  booktitle={CVPR},\n  year={2020}\n}"),
    SourceInfo("omnidrive", "OmniDrive-nuScenes", "release of NVlabs/OmniDrive",
               "NVIDIA non-commercial license (annotations); nuScenes terms apply to the derived data",
               "https://github.com/NVlabs/OmniDrive",
               "Wang et al., OmniDrive: A Holistic Vision-Language Dataset for Autonomous Driving with "
               "Counterfactual Reasoning, CVPR 2025.",
               "@inproceedings{wang2025omnidrive,\n  title={OmniDrive: A Holistic Vision-Language Dataset for "
               "Autonomous Driving with Counterfactual Reasoning},\n  author={Wang, Shihao and others},\n"
               "  booktitle={CVPR},\n  year={2025}\n}"),
    SourceInfo("nuinteract", "NuInteract", "dense captions (all_caption_public)",
               "no explicit license in the public material: research use only; nuScenes terms apply",
               "https://arxiv.org/abs/2505.08725",
               "Zhao et al., Extending Large Vision-Language Model for Diverse Interactive Tasks in "
               "Autonomous Driving (DriveMonkey / NuInteract), arXiv 2505.08725, 2025.",
               "@article{zhao2025nuinteract,\n  title={Extending Large Vision-Language Model for Diverse "
               "Interactive Tasks in Autonomous Driving},\n  author={Zhao, Zongchuang and others},\n"
               "  journal={arXiv preprint arXiv:2505.08725},\n  year={2025}\n}"),
    SourceInfo("nuscenes_qa", "NuScenes-QA", "release questions (train/val)",
               "MIT (repository license); nuScenes terms apply to the data",
               "https://github.com/qiantianwen/NuScenes-QA",
               "Qian et al., NuScenes-QA: A Multi-modal Visual Question Answering Benchmark for Autonomous "
               "Driving Scenario, AAAI 2024.",
               "@inproceedings{qian2024nuscenesqa,\n  title={NuScenes-QA: A Multi-modal Visual Question "
               "Answering Benchmark for Autonomous Driving Scenario},\n  author={Qian, Tianwen and others},\n"
               "  booktitle={AAAI},\n  year={2024}\n}"),
    SourceInfo("drivelm", "DriveLM-nuScenes", "v1.1", "CC BY-NC-SA 4.0 (language data); nuScenes terms apply",
               "https://github.com/OpenDriveLab/DriveLM",
               "Sima et al., DriveLM: Driving with Graph Visual Question Answering, ECCV 2024.",
               "@inproceedings{sima2024drivelm,\n  title={DriveLM: Driving with Graph Visual Question "
               "Answering},\n  author={Sima, Chonghao and others},\n  booktitle={ECCV},\n  year={2024}\n}"),
)

#: (stage, option, default = the released HERMES code's value, note on the paper / alternatives)
OPTIONS: tuple[tuple[str, str, Any, str], ...] = (
    ("targets", "roi", TargetsConfig.roi, f"paper text: z in [-3, 5] -> {list(PAPER_ROI)}"),
    ("targets", "ego_box", TargetsConfig.ego_box, "ego-body removal box (x lateral, y forward), no z test"),
    ("targets", "sweeps", TargetsConfig.sweeps, "> 0: ViDAR-style aggregation of previous sweeps"),
    ("targets", "max_range", TargetsConfig.max_range, "HERMES applies no range cap"),
    ("targets", "future_frame", TargetsConfig.future_frame, "'frame0': futures in frame 0's LiDAR frame"),
    ("poses", "offsets", PosesConfig.offsets, "keyframe steps for 0, +1, +2, +3 s"),
    ("poses", "can_bus_rule", PosesConfig.can_bus_rule, "'last_at_or_before': the natural CAN message choice"),
    ("poses", "plan_steps", PosesConfig.plan_steps, "OmniDrive-style planning horizon (0.5 s steps)"),
    ("poses", "command_threshold_m", PosesConfig.command_threshold_m, "LEFT / RIGHT / FORWARD rule"),
    ("augment", "camera_order", AugmentConfig.camera_order, "not public: the BEVFormer order is assumed"),
    ("augment", "stitch_separator", AugmentConfig.stitch_separator, "not public: how stitched captions join"),
    ("augment", "stitch_with_view_names", AugmentConfig.stitch_with_view_names, "not public"),
    ("augment", "mask_value", AugmentConfig.mask_value, "not public: constant mask image (0 = black)"),
    ("shards", "image_size", ShardsConfig.image_size, "None: original 1600x900 JPEG bytes (no resize)"),
)

RECIPES: tuple[tuple[str, str, str], ...] = (
    ("joint", "keyframes", "stage 3: images, calibration, 4 frames of ray targets + can_bus, plan, conversation"),
    ("align", "keyframes", "stage 2-1: each keyframe as its 7 masked-caption variants (MASKED_CAM -1..5)"),
    ("refine", "keyframes", "stage 2-2: OmniDrive description (+ NuInteract captions)"),
    ("pretrain", "sweeps", "stage 1: the 12 Hz sweep frames, current frame only, no text"),
    ("eval", "keyframes", "evaluation on val, in order, with the all-futures-valid flag"),
)

LIMITATIONS: tuple[str, ...] = (
    "NuScenes-QA questions are generated from 360-degree 3D box labels: some ask about objects that "
    "are not visible in any camera image.",
    "DriveLM annotates only a small part of the keyframes (~14% of train); OmniDrive and NuInteract "
    "files are missing for some tokens and some OmniDrive file names do not match tokens: the join "
    "coverage table above says how many keyframes each source reached.",
    "At the end of a scene the future frames are filled with the last valid frame (hold last); use "
    "the per-frame `valid` flags for a masked loss and `all_futures_valid` for evaluation.",
    "Scenes without CAN bus data get zero can_bus vectors (flagged `can_available = false`).",
    "The masked-caption augmentation's camera order, caption stitching and mask image are not public; "
    "the values used are listed under the options above.",
    "Images are stored as captured (no normalisation, resize or crop); normalisation is a model choice.",
    "Shard statistics describe this build only: a build of a small or synthetic dataroot (such as the "
    "demo world) says nothing about full nuScenes.",
)


# -------------------------------------------------------------------------------------- rendering
def md_table(headers: Sequence[str], rows: Iterable[Sequence[Any]]) -> str:
    def cell(v: Any) -> str:
        if v is None:
            return "-"
        if isinstance(v, float):
            return f"{v:g}" if abs(v) < 1e15 else str(v)
        return str(v).replace("|", "\\|").replace("\n", " ")

    lines = ["| " + " | ".join(headers) + " |", "|" + "|".join("---" for _ in headers) + "|"]
    lines += ["| " + " | ".join(cell(v) for v in row) + " |" for row in rows]
    return "\n".join(lines)


def size_category(n: int) -> str:
    for limit, name in ((1_000, "n<1K"), (10_000, "1K<n<10K"), (100_000, "10K<n<100K"),
                        (1_000_000, "100K<n<1M"), (10_000_000, "1M<n<10M")):
        if n < limit:
            return name
    return "n>10M"


def front_matter(stats: dict[str, Any], *, sources: Sequence[str], package_version: str,
                 config_hash: str) -> dict[str, Any]:
    set_name, split, sh = stats["set"], stats["split"], stats["shards"]
    return {
        "license": "other",
        "license_name": "nuscenes-terms-and-cc-by-nc-sa-4.0-non-commercial",
        "license_link": "https://www.nuscenes.org/terms-of-use",
        "pretty_name": f"hermes-shards {split} {set_name}",
        "task_categories": ["visual-question-answering", "image-to-text", "robotics"],
        "size_categories": [size_category(int(sh["samples"]))],
        "source_datasets": [f"extended|{s}" for s in sources],
        "tags": ["webdataset", "autonomous-driving", "nuscenes", "lidar", "world-model"],
        "configs": [{"config_name": set_name, "data_files": [{"split": split, "path": sh["glob"]}]}],
        "dataset_info": {"config_name": set_name, "download_size": int(sh["bytes"]),
                         "splits": [{"name": split, "num_examples": int(sh["samples"]),
                                     "num_bytes": int(sh["bytes"]), "num_shards": int(sh["shards"])}]},
        "hermes_shards": {"package_version": package_version, "schema_version": stats.get("schema_version"),
                          "build_config_hash": config_hash, "shards_config_hash": stats.get("config_hash")},
    }


def composition(stats: dict[str, Any]) -> str:
    sh, tables = stats["shards"], stats["split_tables"]
    rows: list[tuple[str, Any]] = [
        ("keyframes in the split (index table)", tables.get("keyframes")),
        ("scenes in the split (index table)", tables.get("scenes")),
        ("scenes with CAN bus data", tables.get("scenes_with_can")),
        ("samples in this set", sh["samples"]),
        ("scenes in this set", sh["scenes"]),
        ("shards", sh["shards"]),
        ("shard bytes (total)", sh["bytes"]),
        ("samples per shard (median)", sh["shard_samples"]["median"]),
        ("bytes per sample (mean)", sh["sample_bytes"]["mean"]),
        ("camera image size (W x H, samples)", ", ".join(f"{k}: {v}" for k, v in sh["image_sizes"].items()) or None),
    ]
    if stats["set"] == "keyframes":
        rows += [("keyframes with all futures valid", sh["all_futures_valid"]),
                 ("masked-caption examples", sh["masked_examples"]),
                 ("keyframes with masked captions", sh["keyframes_with_masked"])]
    return md_table(("quantity", "value"), rows)


def members_table(stats: dict[str, Any]) -> str:
    mb = stats["shards"]["member_bytes"]
    return md_table(("member", "samples", "mean bytes", "min", "max", "total bytes"),
                    [(m, d["samples"], d["mean"], d["min"], d["max"], d["total"]) for m, d in mb.items()])


def dist_table(d: dict[str, Any]) -> str:
    keys = ("count", "mean", "min", "p5", "p25", "median", "p75", "p95", "max")
    return md_table(keys, [[d.get(k) for k in keys]])


def text_table(stats: dict[str, Any]) -> str:
    parts = []
    text = stats.get("text") or {}
    if text:
        cols = sorted({k for v in text.values() for k in v})
        parts.append("Join coverage per source (from `text/report.json`):\n\n"
                     + md_table(["source", *cols], [[s, *[v.get(c) for c in cols]] for s, v in text.items()]))
        if stats.get("text_reasons"):
            parts.append("Text records set aside, by source and reason (from `text/report.json`):\n\n"
                         + md_table(("source", "reason", "count"),
                                    [(r["source"], r["reason"], r["count"]) for r in stats["text_reasons"]]))
    else:
        parts.append("No text report in this build (the text stage did not run or wrote none).")
    recs = stats["shards"].get("text_records") or {}
    if recs:
        parts.append("Text records carried in this set's samples, by source:\n\n"
                     + md_table(("source", "records"), sorted(recs.items())))
    if stats.get("augment"):
        parts.append("Masked-caption augmentation report (stage `augment`):\n\n"
                     + md_table(("quantity", "value"), sorted(stats["augment"].items())))
    return "\n\n".join(parts)


def tokens_section(tokens: dict[str, Any] | None) -> str:
    if not tokens:
        return ("No tokenizer was given to this build, so token lengths were not measured "
                "(`pipeline tokens --tokenizer PATH` measures them with a local tokenizer).")
    from pipeline.cards.stats import _flat_numbers

    flat = _flat_numbers(tokens)
    out = md_table(("quantity", "value"), sorted(flat.items()))
    if tokens.get("lengths"):
        from pipeline.cards.stats import distribution

        out += ("\n\nTokens per conversation:\n\n" + dist_table(distribution(tokens["lengths"]))
                + "\n\n![token lengths](token_lengths.png)")
    return out


def stages_section(config: Any, manifests: dict[str, dict[str, Any]]) -> str:
    parts = []
    for name in config.STAGE_FIELDS:
        m = manifests.get(name)
        values = m["config"] if m and "config" in m else config.stage(name).to_dict()
        status = (f"ran, config hash `{m.get('config_hash')}`" if m else "not run in this build")
        rows = [(k, json.dumps(v)) for k, v in values.items()]
        parts.append(f"**{name}** ({status})\n\n" + md_table(("option", "value"), rows))
    parts.append(f"Error policy: `{config.run.on_error}`.")
    return "\n\n".join(parts)


def options_table(config: Any) -> str:
    rows = []
    for stage, option, default, note in OPTIONS:
        chosen = _plain(getattr(config.stage(stage), option))
        hermes = _plain(default)
        rows.append((f"{stage}.{option}", json.dumps(chosen), json.dumps(hermes),
                     "yes" if chosen == hermes else "**no**", note))
    return md_table(("option", "this build", "HERMES code", "same", "note"), rows)


def _plain(v: Any) -> Any:
    return list(v) if isinstance(v, tuple) else v


def accounting_tables(stats: dict[str, Any]) -> tuple[str, str]:
    acc = stats["accounting"]
    if not acc:
        return "No stage manifests found.", ""
    rows = []
    for stage, a in acc.items():
        rows.append((stage, "all", a["in"], a["out"], a["quarantined"], a["quarantine_records"]))
        for source, c in a["sources"].items():
            n_rec = sum(r["count"] for r in a["reasons"] if r["source"] == source)
            rows.append((stage, source, c["in"], c["out"], c["quarantined"], n_rec))
    units = md_table(("stage", "source", "in", "out", "quarantined", "quarantine records"), rows)
    other = [(s, k, v) for s, a in acc.items() for k, v in a["other"].items()]
    if other:
        units += "\n\nOther counters of the stage manifests:\n\n" + md_table(("stage", "counter", "value"), other)
    rows = [(s, r["source"], r["reason"], r["count"]) for s, a in acc.items() for r in a["reasons"]]
    reasons = md_table(("stage", "source", "reason", "count"), rows) if rows else "Nothing was quarantined."
    return units, reasons


def sources_table(nuscenes_version: str) -> str:
    rows = [(s.pretty, nuscenes_version if s.name == "nuscenes" else s.version, s.license, s.url, s.citation)
            for s in SOURCES]
    return md_table(("source", "version", "license", "url", "citation"), rows)


def loading_section(split: str) -> str:
    blocks = []
    for recipe, set_name, what in RECIPES:
        target = "OUT/val" if recipe == "eval" else f"OUT/{split}"
        blocks.append(f"- `{recipe}` ({set_name} set; {what}):\n\n  ```python\n"
                      f"  from pipeline.loader import ShardDataset\n"
                      f"  ds = ShardDataset(\"{target}\", recipe=\"{recipe}\")\n  ```")
    return "\n".join(blocks)


def render_card(stats: dict[str, Any], *, config: Any, manifests: dict[str, dict[str, Any]],
                nuscenes_version: str, sources: Sequence[str], package_version: str,
                git_commit: str | None, plots: dict[str, str]) -> str:
    """The README.md text of one shard set."""
    from pipeline.resources import card_template

    split, set_name = stats["split"], stats["set"]
    fm = yaml.safe_dump(front_matter(stats, sources=sources, package_version=package_version,
                                     config_hash=config.config_hash()),
                        sort_keys=False, default_flow_style=False).rstrip()
    units, reasons = accounting_tables(stats)
    what = "one sample per keyframe" if set_name == "keyframes" else "one sample per 12 Hz CAM_FRONT sweep"
    values = {
        "front_matter": fm,
        "pretty_name": f"hermes-shards: nuScenes {split} {set_name}",
        "summary": (f"WebDataset shards of the nuScenes `{split}` split ({nuscenes_version}), {what}, built for "
                    f"HERMES++-style driving world models. {stats['shards']['samples']} samples in "
                    f"{stats['shards']['shards']} shards ({stats['shards']['bytes']} bytes)."),
        "composition": composition(stats),
        "members": members_table(stats),
        "member_plot": _img(plots, "member_bytes", "mean bytes per member"),
        "points": dist_table(stats["shards"]["points_per_frame"]),
        "points_plot": _img(plots, "points_per_frame", "points per frame"),
        "text": text_table(stats) if set_name == "keyframes" else "The sweeps set carries no text.",
        "tokens": tokens_section(stats.get("tokens")),
        "package_version": package_version, "git_commit": f"`{git_commit}`" if git_commit else "unknown",
        "nuscenes_version": nuscenes_version, "split": split, "set": set_name,
        "config_hash": config.config_hash(), "schema_version": stats.get("schema_version"),
        "stages": stages_section(config, manifests),
        "options": options_table(config),
        "accounting": units, "reasons": reasons,
        "sources": sources_table(nuscenes_version),
        "citations": "```bibtex\n" + "\n\n".join(s.bibtex for s in SOURCES) + "\n```",
        "limitations": "\n".join(f"- {x}" for x in LIMITATIONS),
        "loading": loading_section(split),
    }
    return Template(card_template(TEMPLATE)).substitute(values)


def _img(plots: dict[str, str], key: str, alt: str) -> str:
    return f"![{alt}]({plots[key]})" if key in plots else ""


__all__ = ["SOURCES", "OPTIONS", "RECIPES", "SourceInfo", "render_card", "front_matter", "md_table",
           "size_category"]
