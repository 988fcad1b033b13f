"""The embedded camera's depth as a real sensor gives it (the ``[depth]`` section): exact, or stereo.

The ray cast gives every pixel its exact depth. A real RGB-D or stereo camera at 25-120 m does not:
its range error grows with the square of the range (a stereo pair's depth error is z^2 sigma_d /
(f b) for a disparity error of sigma_d px, a focal length of f px and a baseline of b m), it returns
nothing from water (a specular, moving surface) nor from surfaces with too little texture to
match, it reports *flying pixels* between a foreground and its background at depth steps, and it
has a maximum range. :class:`DepthSensor` turns an exact depth image into what such a sensor
reports, in this order:

1. flying pixels: a pixel beside a depth step of more than ``edge_jump_m`` (to one of its four
   neighbours) takes, with probability ``flying_pixels``, a depth drawn uniformly between its own
   and that neighbour's;
2. the range error: normal, with sd ``sigma_at_100m_m`` x (z / 100 m)^2;
3. no return (NaN): water pixels with probability ``water_dropout``; pixels whose grey level varies
   by less than ``texture_threshold`` (sd over a 5 x 5 window) with probability
   ``low_texture_dropout``; depths beyond ``max_range_m``; a depth the error made <= 0.

Its draws come from a generator seeded by (the mission's seed, the frame's id), so a frame has the
same depth whenever it is rendered (a resumed mission replays its frames). With ``model = "exact"``
the depth is returned as cast and nothing is drawn.
"""

from __future__ import annotations

import numpy as np
from scipy import ndimage

from landsite.errors import InputError

#: Edge (px) of the window over which the texture (the grey level's sd) is measured.
TEXTURE_WINDOW = 5
#: Depth (m) at which ``sigma_at_100m_m`` is the range error's sd.
REFERENCE_RANGE_M = 100.0


class DepthSensor:
    """What the embedded camera's depth sensor reports (see the module docstring).

    Parameters
    ----------
    cfg : DepthConfig
        The ``[depth]`` section.
    seed : int
        The mission's seed; with a frame's id it seeds that frame's draws.
    """

    def __init__(self, cfg, seed: int) -> None:
        self.cfg, self.seed = cfg, int(seed)

    @property
    def exact(self) -> bool:
        """The depth is returned as cast."""
        return self.cfg.model == "exact"

    def measure(self, depth: np.ndarray, rgb: np.ndarray, water: np.ndarray | None, frame_id: int
                ) -> np.ndarray:
        """The sensor's depth (H, W) float32 (NaN: no return) of the exact ``depth`` (H, W) m (NaN:
        no hit), given the image ``rgb`` (H, W, 3) uint8 (for the texture) and the ``water`` pixels
        (H, W) bool (None: none known), for frame ``frame_id``."""
        z = np.asarray(depth, dtype=np.float32)
        if self.exact:
            return z
        if z.ndim != 2 or np.shape(rgb) != (*z.shape, 3):
            raise InputError(f"depth {z.shape} and rgb {np.shape(rgb)} must be (H, W) and (H, W, 3)")
        if water is not None and np.shape(water) != z.shape:
            raise InputError(f"the water mask {np.shape(water)} must have the depth's shape {z.shape}")
        c = self.cfg
        rng = np.random.default_rng([self.seed, 0xDE97, int(frame_id)])
        out = z.astype(np.float64)
        valid = np.isfinite(out)
        out = self._flying(out, valid, rng)
        out += c.sigma_at_100m_m * (out / REFERENCE_RANGE_M) ** 2 * rng.standard_normal(out.shape)
        lost = ~np.isfinite(out) | (out <= 0.0) | (out > c.max_range_m)
        if water is not None and c.water_dropout > 0:
            lost |= np.asarray(water, dtype=bool) & (rng.random(out.shape) < c.water_dropout)
        if c.low_texture_dropout > 0:
            lost |= (texture(rgb) < c.texture_threshold) & (rng.random(out.shape) < c.low_texture_dropout)
        out[lost] = np.nan
        return out.astype(np.float32)

    def _flying(self, z: np.ndarray, valid: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """Flying pixels at depth steps (step 1 of the module docstring)."""
        c = self.cfg
        if c.flying_pixels <= 0:
            return z
        filled = np.where(valid, z, np.nan)
        best_jump = np.zeros_like(z)
        across = z.copy()
        for axis, shift in ((0, 1), (0, -1), (1, 1), (1, -1)):
            nb = np.roll(filled, shift, axis=axis)
            edge = [slice(None), slice(None)]
            edge[axis] = 0 if shift == 1 else -1
            nb[tuple(edge)] = np.nan  # no neighbour beyond the image's border
            jump = np.abs(nb - filled)
            take = np.isfinite(jump) & (jump > best_jump)
            best_jump[take] = jump[take]
            across[take] = nb[take]
        fly = valid & (best_jump > c.edge_jump_m) & (rng.random(z.shape) < c.flying_pixels)
        out = z.copy()
        out[fly] += rng.random(int(fly.sum())) * (across[fly] - z[fly])
        return out


def texture(rgb: np.ndarray) -> np.ndarray:
    """The grey level's standard deviation (8-bit DN) over a :data:`TEXTURE_WINDOW` square around
    each pixel of ``rgb`` (H, W, 3): (H, W) float64, what a stereo matcher has to match."""
    grey = np.asarray(rgb, dtype=np.float64).mean(axis=2)
    mean = ndimage.uniform_filter(grey, TEXTURE_WINDOW, mode="nearest")
    square = ndimage.uniform_filter(grey * grey, TEXTURE_WINDOW, mode="nearest")
    return np.sqrt(np.maximum(square - mean * mean, 0.0))
