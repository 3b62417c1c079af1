"""The CLI: verbs listed, every option described, failures exit non-zero with a message."""

from __future__ import annotations

import argparse
import subprocess
import sys

import pytest

from pipeline.cli import main, make_parser


def _subparsers(parser: argparse.ArgumentParser) -> dict[str, argparse.ArgumentParser]:
    action = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return dict(action.choices)


def test_every_option_of_every_verb_has_help():
    subs = _subparsers(make_parser())
    assert {"build", "demo", "fixture", "verify", "inspect"} <= set(subs)
    for name, p in subs.items():
        for action in p._actions:
            if isinstance(action, argparse._HelpAction):
                continue
            assert action.help, f"pipeline {name}: option {action.option_strings or action.dest} has no help"


@pytest.mark.parametrize("argv", [["--help"], ["build", "--help"], ["fixture", "--help"]])
def test_help_runs(argv):
    proc = subprocess.run([sys.executable, "-m", "pipeline", *argv], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0 and "usage: pipeline" in proc.stdout


def test_build_with_missing_dataroot_fails_with_message(tmp_path, capsys):
    code = main(["build", "--split", "mini_train", "--version", "v1.0-mini", "--nuscenes", str(tmp_path / "nope"),
                 "--out", str(tmp_path / "out"), "--no-progress"])
    assert code == 2
    assert "nuScenes dataroot not found" in capsys.readouterr().err


def test_build_wrong_split_for_version(tmp_path, real_root, capsys):
    code = main(["build", "--split", "train", "--version", "v1.0-mini", "--nuscenes", str(real_root / "nuscenes"),
                 "--out", str(tmp_path / "out"), "--no-progress", "--workers", "1", "--stages", "index"])
    assert code == 2 and "is not a split of v1.0-mini" in capsys.readouterr().err
