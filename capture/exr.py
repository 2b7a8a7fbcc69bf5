"""Float32 linear RGB OpenEXR files (H x W x 3), written atomically."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import OpenEXR


def write_exr(path: str | Path, rgb: np.ndarray) -> None:
    """Write H x W x 3 linear RGB as float32 EXR (ZIP compression)."""
    path = Path(path)
    rgb = np.ascontiguousarray(rgb, dtype=np.float32)
    if rgb.ndim != 3 or rgb.shape[2] != 3:
        raise ValueError(f"expected H x W x 3, got {rgb.shape}")
    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
    tmp = path.with_name(path.name + ".part")
    with OpenEXR.File(header, {"RGB": rgb}) as f:
        f.write(str(tmp))
    os.replace(tmp, path)


def read_exr(path: str | Path) -> np.ndarray:
    """H x W x 3 float32 linear RGB."""
    with OpenEXR.File(str(path)) as f:
        ch = f.channels()
        if "RGB" in ch:
            return np.asarray(ch["RGB"].pixels, dtype=np.float32)
        return np.stack([np.asarray(ch[c].pixels, np.float32) for c in "RGB"], -1)
