"""Histogram / bar PNGs: decodable images whose bars reflect the data."""

from __future__ import annotations

import cv2
import numpy as np

from pipeline.cards.plots import BAR, bar_png, histogram_png


def _bar_pixels(img: np.ndarray) -> np.ndarray:
    return np.all(img == np.array(BAR, np.uint8), axis=-1)


def test_histogram_png_decodes_and_depends_on_data(tmp_path) -> None:
    a = histogram_png([1, 2, 2, 3, 3, 3], tmp_path / "a.png", title="a", xlabel="x")
    b = histogram_png([1] * 5 + [100], tmp_path / "b.png", title="a", xlabel="x")
    ia, ib = cv2.imread(str(a)), cv2.imread(str(b))
    assert ia is not None and ia.shape == (400, 720, 3)
    assert _bar_pixels(ia).any() and not np.array_equal(ia, ib)


def test_histogram_of_nothing_still_writes_a_png(tmp_path) -> None:
    img = cv2.imread(str(histogram_png([], tmp_path / "e.png", title="e", xlabel="x")))
    assert img is not None and not _bar_pixels(img).any()


def test_bar_lengths_are_proportional(tmp_path) -> None:
    img = cv2.imread(str(bar_png(["big", "half"], [10.0, 5.0], tmp_path / "bars.png", title="t")))
    mask = _bar_pixels(img)
    widths = [row.sum() for row in mask if row.any()]
    big, half = max(widths), min(widths)
    assert abs(big / half - 2.0) < 0.05
