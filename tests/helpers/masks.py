"""Pixel-mask helpers for tests and benchmarks."""

from __future__ import annotations

import numpy as np


def dilate(mask: np.ndarray, r: int) -> np.ndarray:
    """``mask`` grown by ``r`` pixels in every direction (a (2r+1)² square; wraps at the border)."""
    out = mask.copy()
    for dy in range(-r, r + 1):
        for dx in range(-r, r + 1):
            out |= np.roll(np.roll(mask, dy, 0), dx, 1)
    return out
