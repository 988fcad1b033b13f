"""Staleness: what changed in the city since the operator's map was made.

Changes are spatially coherent blobs painted on free pavement of the truth only (``stale=True``
leaves the operator's label layer as it was): new kiosks, sidewalk works, building sites on plazas
and parking lots, markets of stalls on re-used lots, and small pavilions. They are added until the
requested share of the cells the operator's map calls pavement holds one. Each change is recorded
as (kind, r0, r1, c0, c1) in ``Canvas.changes``; a change box is all hazard (nothing landable).
"""

from __future__ import annotations

import numpy as np

from landsite.world import materials as mat
from landsite.world import sprites
from landsite.world.blocks import BUILDING, CONSTRUCTION, paint_construction
from landsite.world.canvas import CHANGE_KIND, Canvas
from landsite.world.prior_map import PAVEMENT, SIDEWALK, majority_labels


def _find_box(cv: Canvas, rng: np.random.Generator, anchor: tuple[int, int], h: int, w: int,
              tries: int = 12) -> tuple[int, int, int, int] | None:
    """A free pavement box of h x w (or w x h) texels containing ``anchor``, or None."""
    ar, ac = anchor
    for _ in range(tries):
        hh, ww = (h, w) if rng.random() < 0.5 else (w, h)
        r0 = ar - int(rng.integers(0, hh))
        c0 = ac - int(rng.integers(0, ww))
        box = (r0, r0 + hh, c0, c0 + ww)
        if cv.is_free(box, PAVEMENT, margin=1):
            return box
    return None


def _record(cv: Canvas, kind: str, box) -> None:
    r0, r1, c0, c1 = (int(v) for v in box)
    cv.changes.append((CHANGE_KIND[kind], r0, r1, c0, c1))


def _sidewalk_works(cv: Canvas, rng: np.random.Generator, box) -> None:
    r0, r1, c0, c1 = box
    hh, ww = r1 - r0, c1 - c0
    cv.fill(box, CONSTRUCTION, mat.dirt(rng) if rng.random() < 0.6 else mat.concrete(rng),
            mat.DIRT, stale=True)
    barrier = np.zeros((hh, ww), bool)
    barrier[0] = barrier[-1] = True
    barrier[:, 0] = barrier[:, -1] = True
    period = max(2, round(1.0 / cv.texel))
    red = ((np.arange(hh)[:, None] + np.arange(ww)[None, :]) // period) % 2 == 0
    colour = np.where(red[..., None], mat.vary(rng, [200, 50, 40], 0.1),
                      mat.grey(rng, 200, 235)).astype(np.uint8)
    cv.fill(box, CONSTRUCTION, colour, mat.PAINT, 1.0, barrier, stale=True)
    if min(hh, ww) > round(2.2 / cv.texel) and rng.random() < 0.5:  # a skip or pallets inside
        k = round(0.5 / cv.texel)
        sub = (r0 + k, r1 - k, c0 + k, min(c1 - k, c0 + k + round(3 / cv.texel)))
        cv.fill(sub, CONSTRUCTION, mat.bright(rng), mat.PAINT, float(rng.uniform(0.8, 1.6)),
                stale=True)


def _market(cv: Canvas, rng: np.random.Generator, box) -> list[tuple[int, int, int, int]]:
    """Rows of stalls with aisles between them; returns the stall boxes."""
    t = cv.texel
    r0, r1, c0, c1 = box
    size, aisle = round(2.5 / t), round(1.5 / t)
    out = []
    for r in range(r0, r1 - size + 1, size + aisle):
        for c in range(c0, c1 - size + 1, size):
            s = sprites.kiosk(rng, t, 2.5, 2.5)
            cv.stamp(s, r, c, stale=True)
            out.append((r, r + s.shape[0], c, c + s.shape[1]))
    return out


def _pavilion(cv: Canvas, rng: np.random.Generator, box) -> None:
    kind = int(rng.choice([mat.ROOF_GRAVEL, mat.ROOF_MEMBRANE, mat.METAL]))
    cv.fill(box, BUILDING, mat.roof(rng, kind), kind, float(rng.uniform(5.0, 7.0)), stale=True)


def apply_staleness(cv: Canvas, rng: np.random.Generator, share: float, k: int) -> None:
    """Add changes until ``share`` of the prior's pavement cells (``k`` x ``k`` texels) hold one.

    The achieved share can fall short only when the free pavement runs out; it exceeds the target
    by at most the cells of the last change (small changes finish the job).
    """
    if share <= 0:
        return
    t = cv.texel
    cells = majority_labels(cv.prior, k)
    pave = np.isin(cells, PAVEMENT)
    target = round(share * int(pave.sum()))
    covered = np.zeros(cells.shape, bool)
    count = 0
    cand = np.flatnonzero(pave.ravel())
    cell_cols = cells.shape[1]
    attempts = 0
    while count < target and cand.size and attempts < 200 + 60 * target:
        attempts += 1
        cell = int(cand[int(rng.integers(cand.size))])
        i, j = divmod(cell, cell_cols)
        if covered[i, j]:
            continue
        ar, ac = i * k + int(rng.integers(k)), j * k + int(rng.integers(k))
        ground = int(cv.label[ar, ac])
        if ground not in PAVEMENT:
            continue
        remaining = target - count
        kind, dims = _pick_change(rng, ground, remaining, k, t)
        h, w = dims
        while h > 2 and w > 2 and (h // k + 2) * (w // k + 2) > remaining + 2:  # do not overshoot much
            h, w = max(2, int(h * 0.8)), max(2, int(w * 0.8))
        if kind == "kiosk" and remaining <= 4:  # a small kiosk inside the one cell
            box = (i * k + 1, i * k + 1 + h, j * k + 1, j * k + 1 + w)
            if not cv.is_free(box, PAVEMENT):
                continue
        else:
            box = _find_box(cv, rng, (ar, ac), h, w)
            if box is None:
                continue
        boxes = _paint_change(cv, rng, kind, box)
        for b in boxes:
            _record(cv, kind, b)
            r0, r1, c0, c1 = b
            sub = (slice(r0 // k, (r1 - 1) // k + 1), slice(c0 // k, (c1 - 1) // k + 1))
            new = pave[sub] & ~covered[sub]
            count += int(new.sum())
            covered[sub] |= pave[sub]


def _pick_change(rng: np.random.Generator, ground: int, remaining: int, k: int, t: float
                 ) -> tuple[str, tuple[int, int]]:
    """The kind of a change on ``ground`` and its size (texels): a kiosk in one cell when at most 4
    cells are ``remaining``, sidewalk works or a kiosk on sidewalk, else a construction site, a
    market, a pavilion or a kiosk."""
    u = rng.random()
    if remaining <= 4:
        kind, dims = "kiosk", (k - 2, k - 2)
    elif ground == SIDEWALK:
        if u < 0.55:
            kind = "sidewalk_works"
            dims = (round(rng.uniform(1.5, 3.0) / t), round(rng.uniform(4.0, 20.0) / t))
        else:
            kind, dims = "kiosk", (round(rng.uniform(1.5, 3.0) / t), round(rng.uniform(1.5, 3.0) / t))
    elif u < 0.35:
        kind = "construction"
        dims = (round(rng.uniform(6.0, 25.0) / t), round(rng.uniform(6.0, 25.0) / t))
    elif u < 0.6:
        kind = "market"
        dims = (round(rng.uniform(6.5, 16.0) / t), round(rng.uniform(5.0, 15.0) / t))
    elif u < 0.75:
        kind = "pavilion"
        dims = (round(rng.uniform(4.0, 10.0) / t), round(rng.uniform(4.0, 10.0) / t))
    else:
        kind, dims = "kiosk", (round(rng.uniform(1.5, 3.0) / t), round(rng.uniform(1.5, 3.0) / t))
    return kind, dims


def _paint_change(cv: Canvas, rng: np.random.Generator, kind: str, box) -> list:
    """Paint a change of ``kind`` into ``box`` of the canvas; the boxes it covers."""
    if kind == "market":
        return _market(cv, rng, box)
    if kind == "kiosk":
        t = cv.texel
        cv.stamp(sprites.kiosk(rng, t, (box[1] - box[0]) * t, (box[3] - box[2]) * t), box[0], box[2],
                 stale=True)
    elif kind == "sidewalk_works":
        _sidewalk_works(cv, rng, box)
    elif kind == "construction":
        paint_construction(cv, rng, box, stale=True)
    else:
        _pavilion(cv, rng, box)
    return [box]
