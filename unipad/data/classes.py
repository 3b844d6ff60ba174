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

# One RGB colour (0..255) per lidarseg label, shared by every picture and export of the package. Hues follow
# the nuScenes devkit's scheme (vehicles warm, people blue, drivable ground teal, vegetation green), chosen to
# stay apart from each other; 0 = ignore is mid grey.
LIDARSEG_PALETTE: tuple[tuple[int, int, int], ...] = (
    (128, 128, 128),  # ignore
    (90, 90, 150),  # barrier
    (170, 60, 220),  # bicycle
    (200, 30, 30),  # bus
    (255, 158, 20),  # car
    (160, 110, 40),  # construction_vehicle
    (255, 70, 150),  # motorcycle
    (30, 60, 240),  # pedestrian
    (40, 200, 255),  # traffic_cone
    (245, 205, 0),  # trailer
    (240, 100, 60),  # truck
    (0, 200, 180),  # driveable_surface
    (150, 0, 70),  # other_flat
    (90, 20, 110),  # sidewalk
    (140, 190, 70),  # terrain
    (220, 185, 140),  # manmade
    (0, 140, 0),  # vegetation
)
