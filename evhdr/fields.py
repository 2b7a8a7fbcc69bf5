"""Radiance fields F: position (and optionally view direction) -> density and log radiance.

Interface (a Protocol): ``field(x, d) -> (sigma [N], log_radiance [N, 3])`` and
``field.density(x)``, with x [N, 3] points normalised to the field's box [-1, 1]^3 and d [N, 3]
unit directions. The HDR radiance is exp(log_radiance): linear, positive, any dynamic range.
A field that evaluates its radiance apart from its density (``field.radiance(x, d)``) is
rendered in two passes, radiance only where a sample's weight shows (evhdr/model.py).

- ``TensorVMField``: the fast default, a TensoRF-style vector-matrix factorisation (three
  planes and three lines per component, read with 2-D ``grid_sample``) and a tiny MLP.
- ``MLPField``: the paper's (NeRF / HDR-NeRF) MLP with positional encoding, for faithfulness.
"""

from __future__ import annotations

from typing import Protocol

import torch
import torch.nn.functional as F
from torch import nn


class Field(Protocol):
    def __call__(self, x: torch.Tensor, d: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]: ...

    def density(self, x: torch.Tensor) -> torch.Tensor: ...


def positional_encoding(x: torch.Tensor, n_freqs: int) -> torch.Tensor:
    """[N, C] -> [N, C * (1 + 2 * n_freqs)]: x, sin(2^k pi x), cos(2^k pi x)."""
    freqs = (2.0 ** torch.arange(n_freqs, dtype=x.dtype, device=x.device)) * torch.pi
    xf = x[..., None] * freqs  # [N, C, F]
    return torch.cat([x, torch.sin(xf).flatten(-2), torch.cos(xf).flatten(-2)], dim=-1)


_PLANES = ((0, 1), (0, 2), (1, 2))  # plane axes; the line axis is the remaining one
_LINES = (2, 1, 0)


class TensorVM(nn.Module):
    """Vector-matrix factorised feature volume: sum_k plane_k(x_a, x_b) * line_k(x_c)."""

    def __init__(self, n_comp: int, res: int, init_scale: float = 0.1) -> None:
        super().__init__()
        self.planes = nn.ParameterList(
            [nn.Parameter(init_scale * torch.randn(1, n_comp, res, res)) for _ in _PLANES]
        )
        self.lines = nn.ParameterList(
            [nn.Parameter(init_scale * torch.randn(1, n_comp, res, 1)) for _ in _LINES]
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """x [N, 3] in [-1, 1] -> features [N, 3 * n_comp].

        On the CPU the points are read as one batch item per thread (the volume expanded, not
        copied): PyTorch's CPU grid_sample backward runs one thread per batch item, so a single
        batch item left the other cores idle for 40% of a training step (the volume's gradient
        is then the sum of the items' gradients)."""
        n = x.shape[0]
        t = 1 if x.device.type != "cpu" else max(1, min(torch.get_num_threads(), n))
        pad = (-n) % t
        if pad:  # padded with copies of the first points; their features are dropped below
            x = torch.cat([x, x[:pad]])
        feats = []
        for (a, b), c, plane, line in zip(_PLANES, _LINES, self.planes, self.lines, strict=True):
            pg = x[:, (a, b)].view(t, -1, 1, 2)
            lg = torch.stack([torch.zeros_like(x[:, c]), x[:, c]], -1).view(t, -1, 1, 2)
            pf = F.grid_sample(plane.expand(t, -1, -1, -1), pg, align_corners=True)
            lf = F.grid_sample(line.expand(t, -1, -1, -1), lg, align_corners=True)
            feats.append(pf * lf)  # [t, n_comp, N / t, 1]
        f = torch.cat(feats, dim=1)[..., 0]  # [t, 3 * n_comp, N / t]
        return f.transpose(1, 2).reshape(n + pad, -1)[:n]

    @torch.no_grad()
    def upsample(self, res: int) -> None:
        """Resample to res (new Parameter objects: rebuild the optimiser afterwards)."""
        self.planes = nn.ParameterList(
            [
                nn.Parameter(
                    F.interpolate(p.data, size=(res, res), mode="bilinear", align_corners=True)
                )
                for p in self.planes
            ]
        )
        self.lines = nn.ParameterList(
            [
                nn.Parameter(
                    F.interpolate(ln.data, size=(res, 1), mode="bilinear", align_corners=True)
                )
                for ln in self.lines
            ]
        )


class TensorVMField(nn.Module):
    """Fast field: density from a VM volume (softplus), log radiance from a second VM volume
    through a two-layer MLP (optionally given the encoded view direction)."""

    def __init__(
        self,
        res: int = 128,
        density_comp: int = 8,
        app_comp: int = 16,
        hidden: int = 64,
        viewdirs: bool = False,
        log_radiance_bias: float = 0.0,
    ) -> None:
        super().__init__()
        self.sigma_vm = TensorVM(density_comp, res)
        self.app_vm = TensorVM(app_comp, res)
        self.viewdirs = viewdirs
        n_in = 3 * app_comp + (3 * 9 if viewdirs else 0)
        self.mlp = nn.Sequential(nn.Linear(n_in, hidden), nn.ReLU(), nn.Linear(hidden, 3))
        nn.init.constant_(self.mlp[-1].bias, log_radiance_bias)
        self.res = res
        self.density_scale = 10.0

    def density(self, x: torch.Tensor) -> torch.Tensor:
        """Density, 1 / scene unit (evhdr/model.py); starts at softplus(-2) = 0.13."""
        return F.softplus(self.sigma_vm(x).sum(-1) * self.density_scale - 2.0)

    def radiance(self, x: torch.Tensor, d: torch.Tensor) -> torch.Tensor:
        """Log radiance [N, 3] at x [N, 3] seen along d [N, 3]."""
        feat = self.app_vm(x)
        if self.viewdirs:
            feat = torch.cat([feat, positional_encoding(d, 4)], -1)
        return self.mlp(feat)

    def forward(self, x: torch.Tensor, d: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return self.density(x), self.radiance(x, d)

    def upsample(self, res: int) -> None:
        self.sigma_vm.upsample(res)
        self.app_vm.upsample(res)
        self.res = res

    def l1_loss(self) -> torch.Tensor:
        """Mean absolute density feature (TensoRF's sparsity prior)."""
        return sum(p.abs().mean() for p in self.sigma_vm.planes) + sum(
            ln.abs().mean() for ln in self.sigma_vm.lines
        )

    def tv_loss(self) -> torch.Tensor:
        """Total variation of the density planes (a light smoothness prior)."""
        loss = 0.0
        for p in self.sigma_vm.planes:
            loss = loss + (p[..., 1:, :] - p[..., :-1, :]).pow(2).mean()
            loss = loss + (p[..., :, 1:] - p[..., :, :-1]).pow(2).mean()
        return loss


class MLPField(nn.Module):
    """The paper's field: NeRF MLP (8 x 256, skip at layer 4) on positional encodings of x
    (10 frequencies) and d (4 frequencies)."""

    def __init__(
        self,
        width: int = 256,
        depth: int = 8,
        n_freqs: int = 10,
        n_dir_freqs: int = 4,
        log_radiance_bias: float = 0.0,
    ) -> None:
        super().__init__()
        self.n_freqs, self.n_dir = n_freqs, n_dir_freqs
        c_in = 3 * (1 + 2 * n_freqs)
        self.skip = depth // 2
        layers = []
        for k in range(depth):
            n_in = c_in if k == 0 else width + (c_in if k == self.skip else 0)
            layers.append(nn.Linear(n_in, width))
        self.layers = nn.ModuleList(layers)
        self.sigma = nn.Linear(width, 1)
        self.feat = nn.Linear(width, width)
        self.rgb = nn.Sequential(
            nn.Linear(width + 3 * (1 + 2 * n_dir_freqs), width // 2),
            nn.ReLU(),
            nn.Linear(width // 2, 3),
        )
        nn.init.constant_(self.rgb[-1].bias, log_radiance_bias)

    def _trunk(self, x: torch.Tensor) -> torch.Tensor:
        e = positional_encoding(x, self.n_freqs)
        h = e
        for k, layer in enumerate(self.layers):
            if k == self.skip:
                h = torch.cat([h, e], -1)
            h = F.relu(layer(h))
        return h

    def density(self, x: torch.Tensor) -> torch.Tensor:
        return F.softplus(self.sigma(self._trunk(x))[:, 0] - 1.0)

    def forward(self, x: torch.Tensor, d: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        h = self._trunk(x)
        sigma = F.softplus(self.sigma(h)[:, 0] - 1.0)
        rgb = self.rgb(torch.cat([self.feat(h), positional_encoding(d, self.n_dir)], -1))
        return sigma, rgb
