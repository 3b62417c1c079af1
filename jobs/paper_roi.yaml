name: paper_roi
version: 1
description: >
  The paper's stated ROI (x, y in [-51.2, 51.2], z in [-3, 5]) instead of the released code's (-5, 3) z range.
config:
  targets:
    roi: [-51.2, -51.2, -3.0, 51.2, 51.2, 5.0]
