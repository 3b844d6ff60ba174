"""nuScenes class vocabularies shared by every data source.

Detection classes follow the devkit's ``DETECTION_NAMES`` / ``detection_cvpr_2019`` order;
lidarseg classes follow ``LidarsegClassMapper.get_coarse2idx`` (index 0 = ignore/noise,
1..16 the evaluated classes).
"""
from __future__ import annotations

DETECTION_CLASSES: tuple[str, ...] = (
    "car",
    "truck",
    "bus",
    "trailer",
    "construction_vehicle",
    "pedestrian",
    "motorcycle",
    "bicycle",
    "traffic_cone",
    "barrier",
)
NUM_DETECTION_CLASSES = len(DETECTION_CLASSES)

LIDARSEG_IGNORE = 0
LIDARSEG_CLASSES: tuple[str, ...] = (
    "ignore",
    "barrier",
    "bicycle",
    "bus",
    "car",
    "construction_vehicle",
    "motorcycle",
    "pedestrian",
    "traffic_cone",
    "trailer",
    "truck",
    "driveable_surface",
    "other_flat",
    "sidewalk",
    "terrain",
    "manmade",
    "vegetation",
)
NUM_LIDARSEG_CLASSES = len(LIDARSEG_CLASSES) - 1  # 16 evaluated classes, labels 1..16

DET_INDEX: dict[str, int] = {name: i for i, name in enumerate(DETECTION_CLASSES)}
SEG_INDEX: dict[str, int] = {name: i for i, name in enumerate(LIDARSEG_CLASSES)}

# Every detection class is also a lidarseg class of the same name.
DETECTION_TO_LIDARSEG: tuple[int, ...] = tuple(SEG_INDEX[name] for name in DETECTION_CLASSES)
LIDARSEG_TO_DETECTION: dict[int, int] = {seg: det for det, seg in enumerate(DETECTION_TO_LIDARSEG)}

# Stuff classes (no boxes).
STUFF_CLASSES: tuple[str, ...] = tuple(n for n in LIDARSEG_CLASSES[1:] if n not in DET_INDEX)
