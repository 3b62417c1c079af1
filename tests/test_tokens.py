"""Token statistics with a tiny local tokenizer built here (never a hub download)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from pipeline.conversation import assemble_conversation
from pipeline.sources.records import TextRecord
from pipeline.tokens import count_tokens, length_stats, load_tokenizer, render_chat

SPECIAL = ["<unk>", "<s>", "<IMG_CONTEXT>", "<img>", "</img>", "<|im_start|>", "<|im_end|>"]


@pytest.fixture(scope="module")
def tokenizer_dir(tmp_path_factory) -> Path:
    from tokenizers import Tokenizer, models, pre_tokenizers, trainers
    from transformers import PreTrainedTokenizerFast

    tok = Tokenizer(models.WordLevel(unk_token="<unk>"))
    tok.pre_tokenizer = pre_tokenizers.Whitespace()
    trainer = trainers.WordLevelTrainer(special_tokens=SPECIAL)
    tok.train_from_iterator(["the ego car drives on a wide road", "how many cars are there ? two",
                             "please try to imagine the future scene . user assistant system"], trainer=trainer)
    out = tmp_path_factory.mktemp("tok")
    PreTrainedTokenizerFast(tokenizer_object=tok, unk_token="<unk>", bos_token="<s>",
                            additional_special_tokens=SPECIAL[2:]).save_pretrained(out)
    return out


CONV = [{"from": "human", "value": "<image>\nhow many cars are there ?"}, {"from": "gpt", "value": "two"}]


def test_placeholder_expansion_is_counted_exactly(tokenizer_dir):
    tok = load_tokenizer(tokenizer_dir)
    for n in (1, 97):      # the expanded text is slow to tokenize at 2,025 with this toy tokenizer
        assert count_tokens(tok, CONV, image_tokens=n) == count_tokens(tok, CONV, image_tokens=n, expand=True)
    assert count_tokens(tok, CONV, image_tokens=2500) - count_tokens(tok, CONV, image_tokens=2025) == 475


def test_chat_template():
    text = render_chat(CONV, system="S")
    assert text == ("<|im_start|>system\nS<|im_end|>\n<|im_start|>user\n<image>\nhow many cars are there ?"
                    "<|im_end|>\n<|im_start|>assistant\ntwo<|im_end|>\n")


def test_length_stats():
    s = length_stats([1000, 5000, 9000, 4096], (4096, 8192))
    assert s["exceed"] == {"4096": 2, "8192": 1} and s["min"] == 1000 and s["max"] == 9000 and s["n"] == 4


def test_missing_tokenizer_folder_is_a_clear_error(tmp_path):
    from pipeline.errors import PipelineError

    with pytest.raises(PipelineError, match="tokenizer folder not found"):
        load_tokenizer(tmp_path / "nope")


def test_cli_tokens_on_a_built_text_stage(tokenizer_dir, tmp_path, capsys):
    from pipeline.cli import main
    from tests.sources.textworld import make_text_world, run_stage_inline

    tw = make_text_world(tmp_path, scenes=2, keyframes=3)
    run_stage_inline(tw["ctx"], "text")
    run_stage_inline(tw["ctx"], "augment")
    out = tmp_path / "out"
    assert main(["tokens", "--out", str(out), "--split", "mini_train", "--tokenizer", str(tokenizer_dir),
                 "--image-tokens", "4000", "--json", str(tmp_path / "t.json")]) == 0
    report = json.loads((tmp_path / "t.json").read_text())
    assert report["n"] == 3 and report["image_tokens"] == 4000
    assert report["min"] > 4000 and report["exceed"]["8192"] == 0
    assert report["exceed"]["4096"] == 3
    assert main(["tokens", "--out", str(out), "--split", "mini_train", "--tokenizer", str(tokenizer_dir),
                 "--recipe", "caption", "--json", str(tmp_path / "c.json")]) == 0
    assert json.loads((tmp_path / "c.json").read_text())["n"] == 7 * 3 - 5      # one keyframe lacks a view
    capsys.readouterr()
    assert main(["tokens", "--out", str(out), "--split", "mini_train"]) == 2
    assert "no tokenizer given" in capsys.readouterr().err


def test_stage3_conversation_length_grows_with_records(tokenizer_dir):
    tok = load_tokenizer(tokenizer_dir)
    t = "0" * 32
    few = [TextRecord(t, "nuscenes_qa", "qa", 0, "how many cars are there ?", "two")]
    many = few + [TextRecord(t, "nuscenes_qa", "qa", i, "how many cars are there ?", "two") for i in range(1, 20)]
    a = count_tokens(tok, assemble_conversation(few, seed=0))
    b = count_tokens(tok, assemble_conversation(many, seed=0))
    assert b > a > 2025


def test_build_with_tokenizer_puts_lengths_in_summary_and_card(tokenizer_dir, world, client, tmp_path):
    from tests.conftest import run_build

    result = run_build(world, tmp_path, client, stages=None)
    assert "tokens" not in result.report
    from pipeline.build import build
    from pipeline.configs import BuildConfig

    config = BuildConfig().merged({"run": {"progress": False}})
    again = build(config, split="mini_train", nuscenes=world["dataroot"], version=world["version"],
                  text=world["text"], out=tmp_path, client=client, tokenizer=tokenizer_dir, image_tokens=2500)
    tokens = again.report["tokens"]
    n_keyframes = again.summaries[0].counts["out"]
    assert tokens["n"] == n_keyframes and tokens["image_tokens"] == 2500 and tokens["min"] > 2500
    card = (again.ctx.out_path / "keyframes" / "README.md").read_text()
    assert "token" in card.lower() and str(tokens["max"]) in card
