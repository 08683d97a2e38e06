"""Depth-bin targets for the lift's depth distribution, from the renderer's per-pixel depth.

The official ST-P3 trainer can supervise the depth logits with lidar depth (``LIFT.GT_DEPTH``,
off in SAD). Synthetic scenes have exact depth for every pixel, so the target of a frustum
column is known: the nearest surface around the pixel the frustum samples. The nearest (not the
centre ray's) depth is taken over the 8 x 8 block there, so a distant vehicle narrower than a
block still claims its column, as a min-pooled lidar target would.
"""

from __future__ import annotations

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view

DOWNSAMPLE = 8  # the encoder's feature stride, as make_frustum assumes


def _sample_pixels(size: int) -> np.ndarray:
    """Pixel rows (or columns) of the frustum's samples: linspace(0, size - 1, size // 8)."""
    return np.rint(np.linspace(0.0, size - 1.0, size // DOWNSAMPLE)).astype(np.int64)


def depth_targets(
    depth: np.ndarray, d_bound: tuple[float, float, float], ignore_index: int
) -> np.ndarray:
    """(N, H, W) z-depth (inf where nothing was hit) -> (N, H/8, W/8) int64 bin indices.

    Bin k holds depth ``d0 + k * step`` (the frustum's ``arange(*d_bound)``); a surface goes to
    its nearest bin. Columns whose nearest surface lies outside the bins are ``ignore_index``.
    """
    _, h, w = depth.shape
    lower, upper, step = d_bound
    n_bins = len(np.arange(lower, upper, step))
    half = DOWNSAMPLE // 2
    padded = np.pad(depth, ((0, 0), (half, half), (half, half)), constant_values=np.inf)
    # Window r of the padded image covers pixels r - 4 .. r + 3 of the original.
    windows = sliding_window_view(padded, (DOWNSAMPLE, DOWNSAMPLE), axis=(1, 2))
    rows, cols = _sample_pixels(h), _sample_pixels(w)
    nearest = windows[:, rows][:, :, cols].min(axis=(-2, -1))
    with np.errstate(invalid="ignore"):
        bins = np.rint((nearest - lower) / step)
    valid = np.isfinite(bins) & (bins >= 0) & (bins < n_bins)
    return np.where(valid, bins, ignore_index).astype(np.int64)
