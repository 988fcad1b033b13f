"""The procedural city: full-resolution truth layers over a texel grid.

A :class:`City` holds, on a texel :class:`~landsite.grid.Grid` (grid order: row 0 at the south
edge), the surface height (DSM, metres above the flat ground z = 0), the true label id of each
texel, and its albedo colour. Generation, transients and caching build on this type.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from landsite.errors import InputError
from landsite.grid import Grid
from landsite.labels import check_label_array


@dataclass
class City:
    """Truth layers of a city on a texel grid.

    Attributes
    ----------
    grid : Grid
        Texel grid (``grid.cell_size`` is the texel edge, m).
    height : (rows, cols) float32
        Surface height above ground (m), >= 0.
    label : (rows, cols) uint8
        True label id per texel (``landsite.labels``).
    albedo : (rows, cols, 3) uint8
        Surface colour before lighting.
    seed : int
        Seed the city was generated from (-1 for hand-built worlds).
    """

    grid: Grid
    height: np.ndarray
    label: np.ndarray
    albedo: np.ndarray
    seed: int = -1

    def __post_init__(self) -> None:
        shape = self.grid.shape
        h = np.asarray(self.height)
        if h.shape != shape or h.dtype != np.float32:
            raise InputError(f"City.height must be float32 {shape}, got {h.dtype} {h.shape}")
        if not np.all(np.isfinite(h)) or h.min(initial=0.0) < 0:
            raise InputError("City.height must be finite and >= 0 m")
        if np.asarray(self.label).shape != shape:
            raise InputError(f"City.label must have shape {shape}, got {np.asarray(self.label).shape}")
        self.label = check_label_array(self.label, "City.label")
        a = np.asarray(self.albedo)
        if a.shape != (*shape, 3) or a.dtype != np.uint8:
            raise InputError(f"City.albedo must be uint8 {(*shape, 3)}, got {a.dtype} {a.shape}")
        self.height, self.albedo = h, a

    @property
    def texel(self) -> float:
        """Texel edge (m)."""
        return self.grid.cell_size
