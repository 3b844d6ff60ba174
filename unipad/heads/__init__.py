"""Task heads: per-point segmentation (``segmentation``), 3D detection on the unified volume: center-based
(``center_head``, BEV) and query-based (``uvtr_head``, the paper's UVTR head); ``base``: their shared interface."""
