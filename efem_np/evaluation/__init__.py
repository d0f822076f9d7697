"""Scoring segmentations: ScanNet-style AP, the plane + DBSCAN baseline, shape metrics.

- `ap`: matching, precision-recall and AP of predictions against ground-truth scenes (`evaluate`);
- `files`: the same over scene and result files, grouped by category and setup (`evaluate_files`,
  what ``efem-np eval`` prints);
- `baseline`: plane removal + DBSCAN, the classical method the benchmark compares against;
- `metrics`: distances between shapes (Chamfer-L1), for reconstruction quality.
"""

from .ap import (IOU_THRESHOLDS, MIN_REGION_SIZE, average_precision, evaluate, format_masks, mask_summary,
                 precision_recall)
from .baseline import DBSCANConfig, dbscan_segment, write_baseline_result
from .files import evaluate_files, format_table, pair_files
from .metrics import chamfer_l1

__all__ = ["IOU_THRESHOLDS", "MIN_REGION_SIZE", "average_precision", "precision_recall", "evaluate",
           "mask_summary", "format_masks",
           "evaluate_files", "pair_files", "format_table", "DBSCANConfig", "dbscan_segment",
           "write_baseline_result", "chamfer_l1"]
