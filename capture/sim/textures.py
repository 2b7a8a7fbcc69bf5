"""Procedural textures: multi-scale value noise with fine detail, so that COLMAP finds
features and events fire, sampled bilinearly with wrap-around."""

from __future__ import annotations

import numpy as np


def noise_texture(rng: np.random.Generator, size: int = 256, octaves: int = 4) -> np.ndarray:
    """size x size x 3 float32 albedo-like texture in [0, 1] (mean about 0.5)."""
    lum = np.zeros((size, size, 1), np.float32)
    total = 0.0
    for o in range(octaves):
        cells = 4 * 2**o
        amp = 0.65**o
        lum += amp * _upsample_wrap(rng.random((cells, cells, 1)).astype(np.float32), size)
        total += amp
    lum = (lum / total - 0.5) * 2.4 + 0.5  # stretch contrast
    hue = _upsample_wrap(rng.random((8, 8, 3)).astype(np.float32), size)  # mild colour drift
    return np.clip(lum * (0.8 + 0.4 * hue), 0.02, 1.0)


def _upsample_wrap(grid: np.ndarray, size: int) -> np.ndarray:
    cells = grid.shape[0]
    u = (np.arange(size) + 0.5) * cells / size - 0.5
    i0 = np.floor(u).astype(int)
    f = (u - i0).astype(np.float32)
    f = f * f * (3 - 2 * f)  # smoothstep
    i0 %= cells
    i1 = (i0 + 1) % cells
    rows = grid[i0] * (1 - f)[:, None, None] + grid[i1] * f[:, None, None]
    return rows[:, i0] * (1 - f)[None, :, None] + rows[:, i1] * f[None, :, None]


def sample(tex: np.ndarray, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Bilinear, wrapping lookup; u (across), v (down) in texture periods (1.0 = one tile).
    Returns [N, 3]."""
    h, w = tex.shape[:2]
    x = u * w - 0.5
    y = v * h - 0.5
    x0 = np.floor(x)
    y0 = np.floor(y)
    fx = (x - x0).astype(np.float32)[:, None]
    fy = (y - y0).astype(np.float32)[:, None]
    x0 = x0.astype(np.int64) % w
    y0 = y0.astype(np.int64) % h
    x1 = (x0 + 1) % w
    y1 = (y0 + 1) % h
    top = tex[y0, x0] * (1 - fx) + tex[y0, x1] * fx
    bot = tex[y1, x0] * (1 - fx) + tex[y1, x1] * fx
    return top * (1 - fy) + bot * fy
