"""Evaluation metrics of SAD: IoU, panoptic quality and planning L2 / collision rates.

The implementations live in ``metrics_seg`` (IoU, PQ/SQ/RQ) and ``metrics_planning`` (L2,
obj_col, obj_box_col); this module is the one import point.
"""

from sad_deploy.sad.bev_grid import EgoBox
from sad_deploy.train.metrics_planning import (
    PlanningMetric,
    PlanningScores,
    box_collisions,
    ego_footprint_cells,
    point_collisions,
)
from sad_deploy.train.metrics_seg import (
    IntersectionOverUnion,
    PanopticMetric,
    PanopticScores,
    panoptic_frame_counts,
)

__all__ = [
    "EgoBox",
    "IntersectionOverUnion",
    "PanopticMetric",
    "PanopticScores",
    "PlanningMetric",
    "PlanningScores",
    "box_collisions",
    "ego_footprint_cells",
    "panoptic_frame_counts",
    "point_collisions",
]
