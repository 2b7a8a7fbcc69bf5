"""The training dataset (docs/dataset.md) loaded into tensors, and the field's box."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import h5py
import numpy as np
import torch

from capture.errors import EvhdrError


@dataclass
class TrainData:
    frames: torch.Tensor  # [N, H, W, 3] float32 LDR in [0, 1], RGB
    exposure_s: torch.Tensor  # [N] seconds
    timestamps_us: np.ndarray  # [N] exposure starts
    c2w: torch.Tensor  # [N, 4, 4] OpenCV axes
    K: torch.Tensor  # [3, 3]
    width: int
    height: int
    channel: torch.Tensor  # [H, W] int64 (0 R, 1 G, 2 B)
    valid: torch.Tensor  # [H, W] bool
    pairs: torch.Tensor  # [P, 2] frame indices
    counts: torch.Tensor  # [P, H, W] int16 signed event counts
    eexp: torch.Tensor  # [N, H, W] float32
    theta: float
    depth_range: tuple[float, float]
    event_age_us: torch.Tensor | None = None  # [N, H, W] int32, -1 none; older files lack it
    last_polarity: torch.Tensor | None = None  # [N, H, W] int8, 0 none; older files lack it
    event_total: torch.Tensor | None = None  # [P, H, W] int16 ON + OFF; older files lack it
    mono: bool = False  # a mono sensor: every pixel sees the grey radiance (channel map all 0)

    @property
    def n_frames(self) -> int:
        return self.frames.shape[0]


def load_dataset(path: str | Path) -> TrainData:
    path = Path(path)
    if not path.exists():
        raise EvhdrError(f"{path}: no such dataset; make one with `evhdr slice`.")
    try:
        f = h5py.File(path, "r")
    except OSError:
        raise EvhdrError(
            f"{path}: not an HDF5 file; make the dataset with `evhdr slice`."
        ) from None
    with f:
        if f.attrs.get("format") != "evhdr-dataset":
            raise EvhdrError(f"{path}: not an evhdr dataset (no format attribute).")
        rgb = f["frames/rgb"][:]
        scale = 65535.0 if rgb.dtype == np.uint16 else 255.0
        return TrainData(
            frames=torch.from_numpy(rgb.astype(np.float32) / scale),
            exposure_s=torch.from_numpy(f["frames/exposure_us"][:] * 1e-6).float(),
            timestamps_us=f["frames/timestamp_us"][:],
            c2w=torch.from_numpy(f["frames/c2w"][:]).float(),
            K=torch.from_numpy(f["intrinsics/K"][:]).float(),
            width=int(f.attrs["width"]),
            height=int(f.attrs["height"]),
            channel=torch.from_numpy(f["pixels/channel"][:].astype(np.int64)),
            valid=torch.from_numpy(f["pixels/valid"][:]),
            pairs=torch.from_numpy(f["inter/pairs"][:]),
            counts=torch.from_numpy(f["inter/counts"][:].astype(np.int16)),
            eexp=torch.from_numpy(f["intra/eexp"][:]),
            theta=float(f.attrs["theta"]),
            depth_range=tuple(float(v) for v in f["scene/depth_range"][:]),
            event_age_us=_optional(f, "inter/event_age_us"),
            last_polarity=_optional(f, "inter/last_polarity"),
            event_total=_optional_counts(f, "inter/event_total"),
            mono=str(f.attrs.get("pixel_arrangement", "RGGB")) == "MONO",
        )


def _optional(f: h5py.File, name: str) -> torch.Tensor | None:
    return torch.from_numpy(f[name][:]) if name in f else None


def _optional_counts(f: h5py.File, name: str) -> torch.Tensor | None:
    """An event-count array as int16 (a count beyond its range is held at its maximum)."""
    if name not in f:
        return None
    return torch.from_numpy(np.minimum(f[name][:], np.iinfo(np.int16).max).astype(np.int16))


def frustum_aabb(
    K: torch.Tensor, c2w: torch.Tensor, width: int, height: int, far: float
) -> torch.Tensor:
    """[2, 3] box around every camera's frustum out to distance ``far`` (world units)."""
    corners = torch.tensor([[0, 0], [width, 0], [0, height], [width, height]], dtype=K.dtype)
    x = (corners[:, 0] - K[0, 2]) / K[0, 0]
    y = (corners[:, 1] - K[1, 2]) / K[1, 1]
    d = torch.stack([x, y, torch.ones_like(x)], -1)
    d = d / d.norm(dim=-1, keepdim=True)
    pts = [c2w[:, :3, 3]]
    pts.append(
        (c2w[:, None, :3, 3] + far * torch.einsum("nij,kj->nki", c2w[:, :3, :3], d)).reshape(-1, 3)
    )
    p = torch.cat(pts)
    return torch.stack([p.min(0).values, p.max(0).values])
