"""Histogram and bar-chart PNGs for the data card, drawn with numpy + opencv only."""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Sequence

import cv2
import numpy as np

from pipeline.files import atomic_write_bytes

log = logging.getLogger(__name__)

W, H = 720, 400
MARGIN_L, MARGIN_R, MARGIN_T, MARGIN_B = 80, 20, 40, 60
BAR = (180, 120, 40)          # BGR
AXIS = (40, 40, 40)
FONT = cv2.FONT_HERSHEY_SIMPLEX


def _canvas(title: str) -> np.ndarray:
    img = np.full((H, W, 3), 255, np.uint8)
    cv2.putText(img, title[:80], (MARGIN_L, 25), FONT, 0.6, AXIS, 1, cv2.LINE_AA)
    cv2.line(img, (MARGIN_L, H - MARGIN_B), (W - MARGIN_R, H - MARGIN_B), AXIS, 1)
    cv2.line(img, (MARGIN_L, MARGIN_T), (MARGIN_L, H - MARGIN_B), AXIS, 1)
    return img


def _fmt(v: float) -> str:
    if abs(v) >= 1e6:
        return f"{v / 1e6:.1f}M"
    if abs(v) >= 1e4:
        return f"{v / 1e3:.0f}k"
    return f"{v:.0f}" if float(v).is_integer() or abs(v) >= 100 else f"{v:.2f}"


def _bars(img: np.ndarray, heights: Sequence[float]) -> list[tuple[int, int, int, int]]:
    """Draw bars scaled to the tallest; returns their rectangles (x0, y0, x1, y1)."""
    n = len(heights)
    top = max(max(heights), 1)
    plot_w, plot_h = W - MARGIN_L - MARGIN_R, H - MARGIN_T - MARGIN_B
    rects = []
    for i, h in enumerate(heights):
        x0 = MARGIN_L + int(i * plot_w / n) + 1
        x1 = MARGIN_L + int((i + 1) * plot_w / n) - 1
        y0 = H - MARGIN_B - int(round(plot_h * h / top))
        if h > 0:
            cv2.rectangle(img, (x0, y0), (max(x1, x0), H - MARGIN_B - 1), BAR, -1)
        rects.append((x0, y0, x1, H - MARGIN_B))
    cv2.putText(img, _fmt(top), (5, MARGIN_T + 5), FONT, 0.45, AXIS, 1, cv2.LINE_AA)
    cv2.putText(img, "0", (MARGIN_L - 15, H - MARGIN_B), FONT, 0.45, AXIS, 1, cv2.LINE_AA)
    return rects


def _write(img: np.ndarray, path: Path) -> Path:
    ok, buf = cv2.imencode(".png", img)
    if not ok:
        raise RuntimeError(f"opencv could not encode {path}")
    atomic_write_bytes(path, buf.tobytes())
    return path


def histogram_png(values: Sequence[float], path: Path | str, *, title: str, xlabel: str,
                  bins: int = 30) -> Path:
    """A histogram of `values` (counts per bin, bin edges labelled at the ends and middle)."""
    arr = np.asarray(values, dtype=np.float64)
    img = _canvas(f"{title} (n={arr.size})")
    if arr.size:
        lo, hi = float(arr.min()), float(arr.max())
        if hi <= lo:
            lo, hi = lo - 0.5, hi + 0.5
        counts, edges = np.histogram(arr, bins=bins, range=(lo, hi))
        _bars(img, counts.tolist())
        for frac, edge in ((0.0, edges[0]), (0.5, edges[len(edges) // 2]), (1.0, edges[-1])):
            x = MARGIN_L + int(frac * (W - MARGIN_L - MARGIN_R)) - 15
            cv2.putText(img, _fmt(edge), (x, H - MARGIN_B + 20), FONT, 0.45, AXIS, 1, cv2.LINE_AA)
    else:
        cv2.putText(img, "no data", (W // 2 - 40, H // 2), FONT, 0.7, AXIS, 1, cv2.LINE_AA)
    cv2.putText(img, xlabel[:80], (MARGIN_L, H - 15), FONT, 0.5, AXIS, 1, cv2.LINE_AA)
    return _write(img, Path(path))


def bar_png(labels: Sequence[str], values: Sequence[float], path: Path | str, *, title: str) -> Path:
    """Horizontal bars, one per label (e.g. mean bytes per shard member), value printed at the end."""
    img = np.full((H, W, 3), 255, np.uint8)
    cv2.putText(img, title[:80], (10, 25), FONT, 0.6, AXIS, 1, cv2.LINE_AA)
    left, right = 150, W - 90
    n = max(len(values), 1)
    row = (H - MARGIN_T - 10) / n
    top = max(max(values, default=0), 1)
    cv2.line(img, (left, MARGIN_T), (left, H - 10), AXIS, 1)
    for i, (label, v) in enumerate(zip(labels, values)):
        y0 = int(MARGIN_T + i * row) + 2
        y1 = int(MARGIN_T + (i + 1) * row) - 2
        x1 = left + int(round((right - left) * v / top))
        if v > 0:
            cv2.rectangle(img, (left + 1, y0), (x1, y1), BAR, -1)
        ymid = (y0 + y1) // 2 + 5
        cv2.putText(img, str(label)[:20], (5, ymid), FONT, 0.45, AXIS, 1, cv2.LINE_AA)
        cv2.putText(img, _fmt(v), (x1 + 5, ymid), FONT, 0.45, AXIS, 1, cv2.LINE_AA)
    return _write(img, Path(path))
