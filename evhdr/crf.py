"""The learned camera response G: per-channel MLP from log exposure
(ln R + ln dt + ln E_exp, dt in seconds) to an LDR value in [0, 1] (the paper's Eq. 6,
following HDR-NeRF's tone mapper).

``monotone=True`` (default) parameterises each channel's MLP with positive weights and monotone
activations, so G is increasing by construction; ``monotone=False`` is a plain MLP (the paper's),
whose monotonicity is then only measured."""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn


def _inv_softplus(y: float) -> torch.Tensor:
    return torch.log(torch.expm1(torch.tensor(y)))


class CRF(nn.Module):
    def __init__(self, hidden: int = 32, monotone: bool = True, channels: int = 3) -> None:
        super().__init__()
        self.monotone = monotone
        # start as a gentle S-curve through (0, 0.5): about 0.1 LDR per unit of log exposure,
        # spanning ~20 units (a wide, flat start; the data steepens it)
        g = torch.Generator().manual_seed(0)
        jitter = 0.01 * torch.randn(channels, hidden, generator=g)
        self.w1 = nn.Parameter(_inv_softplus(0.3) + jitter)
        self.b1 = nn.Parameter(torch.linspace(-3, 3, hidden).repeat(channels, 1))
        self.w2 = nn.Parameter(torch.full((channels, hidden), float(_inv_softplus(0.15))))
        self.b2 = nn.Parameter(torch.zeros(channels))

    def _weights(self) -> tuple[torch.Tensor, torch.Tensor]:
        if self.monotone:
            return F.softplus(self.w1), F.softplus(self.w2)
        return self.w1, self.w2

    def forward(self, ln_exposure: torch.Tensor) -> torch.Tensor:
        """ln_exposure [N, C] -> LDR [N, C] in (0, 1); channel c uses head c."""
        w1, w2 = self._weights()
        h = torch.tanh(ln_exposure[..., None] * w1 + self.b1)  # [N, C, H]
        return torch.sigmoid((h * w2).sum(-1) + self.b2)

    @torch.no_grad()
    def curve(self, ln_exposure: torch.Tensor) -> torch.Tensor:
        """Sample the response: ln_exposure [K] -> [K, C]."""
        c = self.b2.shape[0]
        return self(ln_exposure[:, None].expand(-1, c))


def log_convexity(ln_g: torch.Tensor, step: float) -> torch.Tensor:
    """How far a sampled response's log bends upward: ln_g [K, C] = ln G at K points ``step``
    apart in log exposure -> mean over points and channels of max(0, d^2 ln G / ds^2)^2
    (1 / log-exposure unit^4). Zero for a response whose log is concave in log exposure,
    which gamma curves (ln G linear), a linear sensor clipping at white, film-like S-curves and
    sigmoids all are; a multi-slope (knee) sensor is not. What it charges is a response that
    steepens with exposure, in log: the shape that one exposure cannot tell apart from a
    field whose bright log range is squeezed (G o h^-1 with h(ln R) fits the frames as well as
    G with ln R, for any increasing h)."""
    d2 = (ln_g[2:] - 2 * ln_g[1:-1] + ln_g[:-2]) / step**2
    return torch.relu(d2).pow(2).mean()


def crf_log_convexity(crf: CRF, lo: float, hi: float, n: int = 65) -> torch.Tensor:
    """``log_convexity`` of ``crf`` sampled at n points over [lo, hi] (its input: log
    exposure), differentiable in the CRF's parameters."""
    s = torch.linspace(lo, hi, n, device=crf.b2.device)
    g = crf(s[:, None].expand(-1, crf.b2.shape[0]))
    return log_convexity(torch.log(g.clamp(min=1e-6)), (hi - lo) / (n - 1))


def monotonicity(curve: torch.Tensor) -> float:
    """Fraction of consecutive steps of a sampled curve [K, C] that do not decrease."""
    d = curve[1:] - curve[:-1]
    return float((d >= -1e-7).float().mean())
