"""The fixed semantic class list.

The segmentation head of the paper has 24 output channels.  curbkit fixes the meaning of
all 24 ids once, here, for the simulator's label images, the lidar ground-truth labels,
the segmenter and the rerun AnnotationContext.  Ids 0..15 are produced by the built-in
drive; 16..23 are reserved (documented, never emitted by the simulator) so that a real
dataset's extra classes can be mapped in without changing the network's output size.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["SemanticClass", "CLASSES", "NUM_CLASSES", "CLASS_ID", "CURB", "palette", "SIMULATED_IDS", "curb_colors"]


@dataclass(frozen=True)
class SemanticClass:
    id: int
    name: str
    color: tuple[int, int, int]  # RGB for label visualisation
    simulated: bool = True


CLASSES: tuple[SemanticClass, ...] = (
    SemanticClass(0, "unlabeled", (0, 0, 0)),  # outside the fisheye image circle
    SemanticClass(1, "road", (128, 64, 128)),
    SemanticClass(2, "lane_marking", (255, 255, 255)),
    SemanticClass(3, "curb", (255, 0, 0)),
    SemanticClass(4, "sidewalk", (244, 35, 232)),
    SemanticClass(5, "terrain", (152, 251, 152)),  # grass verge, ground beyond the sidewalk
    SemanticClass(6, "vegetation", (107, 142, 35)),  # trees
    SemanticClass(7, "building", (70, 70, 70)),
    SemanticClass(8, "pole", (153, 153, 153)),
    SemanticClass(9, "traffic_sign", (220, 220, 0)),
    SemanticClass(10, "car", (0, 0, 142)),
    SemanticClass(11, "sky", (70, 130, 180)),
    SemanticClass(12, "ego_vehicle", (120, 10, 10)),  # the bus's own body in the fisheye view
    SemanticClass(13, "traffic_island", (250, 170, 160)),  # the paved top of a curbed island
    SemanticClass(14, "crosswalk", (200, 200, 255)),
    SemanticClass(15, "fence", (190, 153, 153)),
    SemanticClass(16, "person", (220, 20, 60), simulated=False),
    SemanticClass(17, "rider", (255, 0, 0), simulated=False),
    SemanticClass(18, "truck", (0, 0, 70), simulated=False),
    SemanticClass(19, "bus", (0, 60, 100), simulated=False),
    SemanticClass(20, "bicycle", (119, 11, 32), simulated=False),
    SemanticClass(21, "wall", (102, 102, 156), simulated=False),
    SemanticClass(22, "traffic_light", (250, 170, 30), simulated=False),
    SemanticClass(23, "other", (81, 0, 81), simulated=False),
)

NUM_CLASSES = len(CLASSES)
assert NUM_CLASSES == 24 and all(c.id == i for i, c in enumerate(CLASSES))

CLASS_ID: dict[str, int] = {c.name: c.id for c in CLASSES}
CURB = CLASS_ID["curb"]
SIMULATED_IDS = tuple(c.id for c in CLASSES if c.simulated)


def palette() -> np.ndarray:
    """(24, 3) uint8 RGB colours indexed by class id (label image -> colour image: ``palette()[labels]``)."""
    return np.array([c.color for c in CLASSES], dtype=np.uint8)


_CURB_PALETTE = (np.random.default_rng(7).uniform(0.25, 1.0, (256, 3)) * 255).astype(np.uint8)


def curb_colors(ids: np.ndarray) -> np.ndarray:
    """A stable random colour per curb id (grey for -1, noise)."""
    ids = np.asarray(ids)
    out = _CURB_PALETTE[np.mod(ids, len(_CURB_PALETTE))]
    out[ids < 0] = (120, 120, 120)
    return out
