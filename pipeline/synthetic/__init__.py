"""The synthetic nuScenes world: an analytic scene, devkit-loadable tables and blobs, and its ground truth.

`generate(out, ...)` is the function of `pipeline.synthetic.generate` (imported eagerly so the name
always means the function, never the submodule).
"""

from __future__ import annotations

from pipeline.synthetic.generate import generate

__all__ = ["generate"]
