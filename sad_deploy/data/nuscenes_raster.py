"""Rasterisation of BEV labels without OpenCV: integer polygons and thick polylines.

The official labels are drawn with `cv2.fillPoly` (boxes, map polygons) and
`cv2.polylines(..., thickness=2)` (map lines) on integer vertices. `fill_polygon` reproduces
fillPoly's rule: the even-odd scanline interior at integer pixel centres (the crossings of
`sad_deploy.sad.bev_grid.even_odd_crossings`, spans closed at both ends) plus the 8-connected
Bresenham outline of every edge. `draw_polyline` marks the pixels within half the thickness of
a segment, which is what OpenCV's thick-line rectangle plus round caps covers.
"""

from __future__ import annotations

import itertools

import numpy as np

from sad_deploy.sad.bev_grid import even_odd_crossings


def _edge_pixels(p0: np.ndarray, p1: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pixels (cols, rows) of OpenCV's 8-connected Bresenham line between two integer points.

    OpenCV walks from the left end point along the major axis; an exact half-way minor
    coordinate rounds back towards the start point.
    """
    a, b = (p0, p1) if p0[0] <= p1[0] else (p1, p0)
    dc, dr = int(b[0] - a[0]), int(b[1] - a[1])
    n = max(abs(dc), abs(dr))
    if n == 0:
        return np.array([a[0]]), np.array([a[1]])
    k = np.arange(n + 1)
    # Integer form of ceil(n_minor * k / n - 1/2): no float ties.
    if abs(dc) >= abs(dr):
        cols = a[0] + k
        rows = a[1] + np.sign(dr) * -((n - 2 * abs(dr) * k) // (2 * n))
    else:
        rows = a[1] + np.sign(dr) * k
        cols = a[0] + -((n - 2 * dc * k) // (2 * n))
    return cols.astype(np.int64), rows.astype(np.int64)


def _clip_code(x: int, y: int, right: int, bottom: int) -> int:
    return (x < 0) + (x > right) * 2 + (y < 0) * 4 + (y > bottom) * 8


def _clip_line(
    p0: tuple[int, int], p1: tuple[int, int], shape: tuple[int, int]
) -> tuple[tuple[int, int], tuple[int, int]] | None:
    """Clip a segment to the canvas with OpenCV's integer `clipLine`; None if it misses."""
    right, bottom = shape[1] - 1, shape[0] - 1
    (x1, y1), (x2, y2) = p0, p1
    c1, c2 = _clip_code(x1, y1, right, bottom), _clip_code(x2, y2, right, bottom)
    if (c1 & c2) == 0 and (c1 | c2) != 0:
        # Intersections truncate towards zero, as the C++ int64 casts do.
        if c1 & 12:
            a = 0 if c1 < 8 else bottom
            x1 += int((a - y1) * (x2 - x1) / (y2 - y1))
            y1, c1 = a, (x1 < 0) + (x1 > right) * 2
        if c2 & 12:
            a = 0 if c2 < 8 else bottom
            x2 += int((a - y2) * (x2 - x1) / (y2 - y1))
            y2, c2 = a, (x2 < 0) + (x2 > right) * 2
        if (c1 & c2) == 0 and (c1 | c2) != 0:
            if c1:
                a = 0 if c1 == 1 else right
                y1 += int((a - x1) * (y2 - y1) / (x2 - x1))
                x1, c1 = a, 0
            if c2:
                a = 0 if c2 == 1 else right
                y2 += int((a - x2) * (y2 - y1) / (x2 - x1))
                x2, c2 = a, 0
    if c1 | c2:
        return None
    return (x1, y1), (x2, y2)


def _put(mask: np.ndarray, cols: np.ndarray, rows: np.ndarray, value: float) -> None:
    keep = (rows >= 0) & (rows < mask.shape[0]) & (cols >= 0) & (cols < mask.shape[1])
    mask[rows[keep], cols[keep]] = value


def fill_polygon(mask: np.ndarray, vertices: np.ndarray, value: float) -> None:
    """Fill an integer polygon (N, 2) of (col, row) vertices in place, as cv2.fillPoly."""
    pts = np.asarray(vertices, dtype=np.int64).reshape(-1, 2)
    if len(pts) == 0:
        return
    nxt = np.roll(pts, -1, axis=0)
    for a, b in zip(pts, nxt, strict=True):
        clipped = _clip_line((int(a[0]), int(a[1])), (int(b[0]), int(b[1])), mask.shape[:2])
        if clipped is not None:
            _put(mask, *_edge_pixels(np.array(clipped[0]), np.array(clipped[1])), value)
    lo = max(int(pts[:, 1].min()), 0)
    hi = min(int(pts[:, 1].max()), mask.shape[0] - 1)
    p, q = pts.astype(np.float64), nxt.astype(np.float64)
    rows = np.arange(lo, hi + 1, dtype=np.float64)
    hits, crossing = even_odd_crossings(p[:, 1], p[:, 0], q[:, 1], q[:, 0], rows)
    for k, row in enumerate(range(lo, hi + 1)):
        # fillPoly's interior: from each crossing to the next, both ends included.
        xs = np.sort(crossing[hits[:, k], k])
        for xa, xb in zip(xs[0::2], xs[1::2], strict=False):
            c0, c1 = max(int(np.ceil(xa)), 0), min(int(np.floor(xb)), mask.shape[1] - 1)
            if c0 <= c1:
                mask[row, c0 : c1 + 1] = value


_SHIFT = 16
_ONE = 1 << _SHIFT
_HALF = _ONE >> 1


def _tdiv(a: int, b: int) -> int:
    """Integer division truncating towards zero (C semantics)."""
    q = abs(a) // abs(b)
    return q if (a >= 0) == (b > 0) else -q


def _line_subpixel(mask: np.ndarray, p1: list[int], p2: list[int], value: float) -> None:
    """OpenCV `Line2`: an 8-connected line between 16.16 fixed-point end points."""
    dx, dy = p2[0] - p1[0], p2[1] - p1[1]
    major = 0 if abs(dx) > abs(dy) else 1
    if (dx if major == 0 else dy) < 0:
        p1, p2 = p2, p1
        dx, dy = -dx, -dy
    minor = 1 - major
    span = abs(dx if major == 0 else dy) | 1
    step = _tdiv((dy if major == 0 else dx) << _SHIFT, span)
    count = (p2[major] - p1[major]) >> _SHIFT
    pix: list[tuple[int, int]] = [((p2[0] + _HALF) >> _SHIFT, (p2[1] + _HALF) >> _SHIFT)]
    m, n = (p1[major] + _HALF) >> _SHIFT, p1[minor] + _HALF
    for _ in range(count + 1):
        pix.append((m, n >> _SHIFT) if major == 0 else (n >> _SHIFT, m))
        m, n = m + 1, n + step
    cols, rows = np.array(pix, dtype=np.int64).T
    _put(mask, cols, rows, value)


def _fill_convex_subpixel(mask: np.ndarray, v: list[list[int]], value: float) -> None:
    """OpenCV `FillConvexPoly` on 16.16 fixed-point vertices: edge lines plus scanline spans."""
    npts = len(v)
    for k in range(npts):
        _line_subpixel(mask, v[k - 1], v[k], value)
    ys = [(p[1] + _HALF) >> _SHIFT for p in v]
    imin = min(range(npts), key=lambda k: v[k][1])
    y, ymax = ys[imin], min(max(ys), mask.shape[0] - 1)
    # Two edge walkers leave the top vertex clockwise and anticlockwise; x advances per row.
    walk = [
        {"idx": imin, "di": 1, "x": -_ONE, "dx": 0, "ye": y},
        {"idx": imin, "di": npts - 1, "x": -_ONE, "dx": 0, "ye": y},
    ]
    edges = npts
    while y <= ymax:
        for w in walk:
            if y < w["ye"]:
                continue
            idx0, idx = w["idx"], (w["idx"] + w["di"]) % npts
            while edges > 0:
                edges -= 1
                ty = ys[idx]
                if ty > y:
                    xs, xe = v[idx0][0], v[idx][0]
                    w.update(ye=ty, dx=_tdiv((xe - xs) * 2 + (ty - y), 2 * (ty - y)), x=xs, idx=idx)
                    break
                idx0, idx = idx, (idx + w["di"]) % npts
        if edges < 0:
            break
        if y >= 0:
            xl, xr = sorted((walk[0]["x"], walk[1]["x"]))
            c0, c1 = max((xl + _HALF) >> _SHIFT, 0), min((xr + _HALF) >> _SHIFT, mask.shape[1] - 1)
            if c0 <= c1:
                mask[y, c0 : c1 + 1] = value
        for w in walk:
            w["x"] += w["dx"]
        y += 1


def _thick_segment(
    mask: np.ndarray, a: np.ndarray, b: np.ndarray, value: float, thickness: int
) -> None:
    """OpenCV `ThickLine` between integer points: a rectangle of the given width, round caps."""
    p0, p1 = [int(a[0]) << _SHIFT, int(a[1]) << _SHIFT], [int(b[0]) << _SHIFT, int(b[1]) << _SHIFT]
    dx, dy = float(a[0] - b[0]), float(b[1] - a[1])
    length2 = dx * dx + dy * dy
    if length2 > 0:
        r = ((thickness << (_SHIFT - 1)) + (thickness & 1) * _ONE * 0.5) / np.sqrt(length2)
        ox, oy = int(np.rint(dy * r)), int(np.rint(dx * r))
        quad = [
            [p0[0] + ox, p0[1] + oy],
            [p0[0] - ox, p0[1] - oy],
            [p1[0] - ox, p1[1] - oy],
            [p1[0] + ox, p1[1] + oy],
        ]
        _fill_convex_subpixel(mask, quad, value)
    radius = ((thickness << (_SHIFT - 1)) + _HALF) >> _SHIFT
    for c in (a, b):
        _fill_disc(mask, int(c[0]), int(c[1]), radius, value)


def _fill_disc(mask: np.ndarray, col: int, row: int, radius: int, value: float) -> None:
    """Filled integer circle: pixels with squared distance <= radius^2."""
    dr, dc = np.mgrid[-radius : radius + 1, -radius : radius + 1]
    near = dr * dr + dc * dc <= radius * radius
    _put(mask, (col + dc[near]).ravel(), (row + dr[near]).ravel(), value)


def draw_polyline(mask: np.ndarray, vertices: np.ndarray, value: float, thickness: int) -> None:
    """Draw an open polyline of integer (col, row) vertices in place, as cv2.polylines."""
    pts = np.asarray(vertices, dtype=np.int64).reshape(-1, 2)
    if len(pts) == 1:
        _thick_segment(mask, pts[0], pts[0], value, thickness)
    for a, b in itertools.pairwise(pts):
        _thick_segment(mask, a, b, value, thickness)
