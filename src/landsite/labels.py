"""The one label table: ids, names, colours, landing weights, and the truth-side flags.

Two properties of a label are deliberately separate:

* ``weight`` (w_c in [0, 1]) is used only by the sensor side, to turn class probabilities into
  per-pixel landing fitness p = sum_c w_c P[c] (paper eq. 8);
* ``landable`` is used only by truth (``landsite.world.truth``). Truth never reads the weights, so
  tuning them cannot make the evaluation agree with itself.

``transient`` labels (vehicles, street furniture, people) are absent from the prior map and move.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from landsite.errors import InputError


@dataclass(frozen=True)
class Label:
    """One row of the label table."""

    id: int
    name: str
    colour: tuple[int, int, int]
    weight: float
    landable: bool
    transient: bool
    description: str


LABELS: tuple[Label, ...] = (
    Label(0, "void", (0, 0, 0), 0.0, False, False, "unknown / outside the map"),
    Label(1, "building", (70, 70, 70), 0.0, False, False, "building and its roof"),
    Label(2, "road", (128, 64, 128), 0.2, False, False, "carriageway, lane markings included"),
    Label(3, "sidewalk", (244, 35, 232), 0.8, True, False, "sidewalk / pavement"),
    Label(4, "plaza", (250, 170, 160), 0.8, True, False, "paved plaza or parking lot"),
    Label(5, "grass", (152, 251, 152), 0.6, True, False, "lawn, park grass"),
    Label(6, "tree", (107, 142, 35), 0.0, False, False, "tree canopy"),
    Label(7, "water", (0, 130, 180), 0.0, False, False, "pond, canal, fountain"),
    Label(8, "vehicle", (0, 0, 142), 0.0, False, True, "parked or moving vehicle"),
    Label(9, "street_furniture", (220, 220, 0), 0.0, False, True,
          "phone booth, bench, bin, lamp post, kiosk"),
    Label(10, "person", (220, 20, 60), 0.0, False, True, "pedestrian"),
    Label(11, "construction", (190, 153, 153), 0.0, False, False,
          "construction site, fences, containers"),
)

NUM_CLASSES: int = len(LABELS)
BY_NAME: dict[str, Label] = {lab.name: lab for lab in LABELS}
BY_ID: dict[int, Label] = {lab.id: lab for lab in LABELS}

#: (C,) float64 landing weights w_c, indexed by label id.
WEIGHTS = np.array([lab.weight for lab in LABELS], dtype=np.float64)
#: (C,) bool truth-side landable flags, indexed by label id.
LANDABLE = np.array([lab.landable for lab in LABELS], dtype=bool)
#: (C,) bool transient flags, indexed by label id.
TRANSIENT = np.array([lab.transient for lab in LABELS], dtype=bool)
#: (C, 3) uint8 display colours, indexed by label id.
COLOURS = np.array([lab.colour for lab in LABELS], dtype=np.uint8)

for _i, _lab in enumerate(LABELS):  # the table is indexed by id: keep it dense and ordered
    if _lab.id != _i:
        raise RuntimeError(f"label table out of order at {_lab.name!r}")


def label_id(name: str) -> int:
    """Id of the label called ``name``; raises :class:`InputError` naming the bad name."""
    try:
        return BY_NAME[name].id
    except KeyError:
        raise InputError(
            f"unknown label name {name!r}; known labels: {', '.join(BY_NAME)}"
        ) from None


def check_label_array(labels: np.ndarray, what: str = "label raster") -> np.ndarray:
    """Return ``labels`` as uint8 after checking every value is a known label id.

    Raises :class:`InputError` naming the first unknown value and where it occurs.
    """
    arr = np.asarray(labels)
    if arr.dtype.kind not in "iu":
        if arr.dtype.kind == "f" and np.all(np.isfinite(arr)) and np.all(arr == np.round(arr)):
            arr = arr.astype(np.int64)
        else:
            raise InputError(f"{what} must hold integer label ids, got dtype {arr.dtype}")
    bad = (arr < 0) | (arr >= NUM_CLASSES)
    if bad.any():
        idx = tuple(int(k) for k in np.argwhere(bad)[0])
        raise InputError(
            f"{what} holds unknown label id {int(arr[idx])} at index {idx}; "
            f"valid ids are 0..{NUM_CLASSES - 1}"
        )
    return arr.astype(np.uint8)


def colourise(labels: np.ndarray) -> np.ndarray:
    """(..., ) label ids -> (..., 3) uint8 display colours."""
    return COLOURS[check_label_array(labels)]
