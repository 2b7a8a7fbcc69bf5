"""Rays through pixel centres, in torch.

Pixel (i, j) has its centre at (i + 0.5, j + 0.5) (calibrate.camera); K scales exactly with the
image, so a render at scale s uses K * s (fx, fy, cx, cy) and (W, H) * s. Poses are
camera-to-world 4 x 4 with OpenCV axes (x right, y down, z forward)."""

from __future__ import annotations

import torch


def scale_intrinsics(K: torch.Tensor, s: float) -> torch.Tensor:
    """K [3, 3] for an image resized by s (centre convention above)."""
    K = K.clone()
    K[:2] *= s
    return K


def pixel_rays(
    K: torch.Tensor,  # [3, 3]
    c2w: torch.Tensor,  # [..., 4, 4]
    u: torch.Tensor,  # [...] column index (int or float pixel index)
    v: torch.Tensor,  # [...] row index
) -> tuple[torch.Tensor, torch.Tensor]:
    """Origins [..., 3] and unit directions [..., 3] (world) through the centres of pixels
    (u, v)."""
    x = (u.to(K.dtype) + 0.5 - K[0, 2]) / K[0, 0]
    y = (v.to(K.dtype) + 0.5 - K[1, 2]) / K[1, 1]
    d_cam = torch.stack([x, y, torch.ones_like(x)], dim=-1)
    d = torch.einsum("...ij,...j->...i", c2w[..., :3, :3], d_cam)
    d = d / d.norm(dim=-1, keepdim=True)
    return c2w[..., :3, 3].expand_as(d), d


def image_rays(
    K: torch.Tensor, c2w: torch.Tensor, width: int, height: int
) -> tuple[torch.Tensor, torch.Tensor]:
    """Rays of every pixel of a W x H image: origins, directions [H * W, 3], row-major."""
    v, u = torch.meshgrid(torch.arange(height), torch.arange(width), indexing="ij")
    return pixel_rays(K, c2w.expand(height * width, 4, 4), u.reshape(-1), v.reshape(-1))
