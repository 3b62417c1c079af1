"""The CAN bus expansion for a synthetic scene: `<scene>_pose.json` (50 Hz) and `<scene>_meta.json`.

Messages follow the ego trajectory exactly: pos/orientation = ego2global at utime, vel/accel/rotation
rate in the ego frame (accel includes gravity in z, like the real IMU-derived values).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from pipeline.synthetic.world import EgoTrajectory

PERIOD_US = 20000  # 50 Hz


def pose_messages(ego: EgoTrajectory, start_us: int, end_us: int) -> list[dict[str, Any]]:
    """Messages every 20 ms from `start_us` up to and including `end_us`."""
    utimes = np.arange(int(start_us), int(end_us) + 1, PERIOD_US, dtype=np.int64)
    trans, quats = ego.poses(utimes)
    motion = ego.motions(utimes)
    acc, rr, vel = motion["accel"].tolist(), motion["rotation_rate"].tolist(), motion["vel"].tolist()
    pos, ori = trans.tolist(), quats.tolist()
    return [{"accel": acc[i], "orientation": ori[i], "pos": pos[i], "rotation_rate": rr[i], "utime": int(u),
             "vel": vel[i]} for i, u in enumerate(utimes.tolist())]


def meta(messages: list[dict[str, Any]]) -> dict[str, Any]:
    """The derived `_meta.json`: per message type count, frequency, timespan and value statistics."""
    utimes = np.array([m["utime"] for m in messages], dtype=np.float64)
    span = float((utimes[-1] - utimes[0]) / 1e6) if len(utimes) > 1 else 0.0
    stats = {}
    for key in ("accel", "orientation", "pos", "rotation_rate", "vel", "utime"):
        vals = np.array([m[key] for m in messages], dtype=np.float64)
        diff = np.diff(vals, axis=0) if len(vals) > 1 else np.zeros_like(vals)
        stats[key] = {"max": float(vals.max()), "mean": float(vals.mean()), "min": float(vals.min()),
                      "std": float(vals.std()), "max_diff": float(diff.max()) if diff.size else 0.0,
                      "mean_diff": float(diff.mean()) if diff.size else 0.0,
                      "min_diff": float(diff.min()) if diff.size else 0.0,
                      "std_diff": float(diff.std()) if diff.size else 0.0}
    freq = (len(messages) - 1) / span if span > 0 else 0.0
    return {"POSE": {"message_count": len(messages), "message_freq": freq, "timespan": span, "var_stats": stats}}
