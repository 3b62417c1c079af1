"""Configs: dict round trips, stable hashes, named jobs shipped as package data."""

from __future__ import annotations

import pytest
from hypothesis import given, settings, strategies as st

from pipeline.configs import BuildConfig, TargetsConfig, load_job
from pipeline.resources import job_path


def test_round_trip_and_hash_stability():
    config = BuildConfig()
    again = BuildConfig.from_dict(config.to_dict())
    assert again == config and again.config_hash() == config.config_hash()


@settings(max_examples=30, deadline=None)
@given(sweeps=st.integers(0, 10), zmin=st.floats(-10, -0.1), frame=st.sampled_from(["own", "frame0"]))
def test_any_targets_option_changes_only_its_hash(sweeps, zmin, frame):
    base = BuildConfig()
    changed = base.merged({"targets": {"sweeps": sweeps, "roi": [-51.2, -51.2, zmin, 51.2, 51.2, 3.0],
                                       "future_frame": frame}})
    assert BuildConfig.from_dict(changed.to_dict()) == changed
    same = changed.targets == base.targets
    assert (changed.targets.config_hash() == base.targets.config_hash()) == same
    assert changed.poses.config_hash() == base.poses.config_hash()


def test_run_options_are_not_hashed():
    base = BuildConfig()
    other = base.merged({"run": {"workers": 7, "on_error": "strict"}})
    assert other.config_hash() == base.config_hash()


def test_unknown_option_is_a_clear_error():
    with pytest.raises(ValueError, match="unknown option"):
        TargetsConfig.from_dict({"rio": [0] * 6})
    with pytest.raises(ValueError, match="unknown config section"):
        BuildConfig().merged({"target": {}})


@pytest.mark.parametrize("name", ["hermes_pp", "hermes_v1", "paper_roi", "vidar_sweeps", "demo"])
def test_named_jobs_load(name):
    meta, config = load_job(name)
    assert meta["name"] == name and meta["version"] >= 1
    assert isinstance(config, BuildConfig)


def test_paper_roi_job_differs_from_default():
    assert load_job("paper_roi")[1].targets.roi == (-51.2, -51.2, -3.0, 51.2, 51.2, 5.0)
    assert load_job("hermes_pp")[1].targets.roi == (-51.2, -51.2, -5.0, 51.2, 51.2, 3.0)


def test_unknown_job_lists_known_ones():
    from pipeline.errors import PipelineError

    with pytest.raises(PipelineError, match="hermes_pp"):
        job_path("nope")
