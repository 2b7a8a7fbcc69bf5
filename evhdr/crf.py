"""The learned camera response G: per-channel MLP from log exposure
(ln R + ln dt + ln E_exp, dt in seconds) to an LDR value in [0, 1] (the paper's Eq. 6,
following HDR-NeRF's tone mapper).

``monotone=True`` (default) parameterises each channel's MLP with positive weights and monotone
activations, so G is increasing by construction; ``monotone=False`` is a plain MLP (the paper's),
whose monotonicity is then only measured.

``read_noise=True`` models what a frame records in the dark: G then spans exactly 0 (at zero
exposure) to 1 (its MLP's two limits are mapped there), the sensor adds Gaussian noise of a
learned std per channel to the exposure before G clips it at zero, and ``observed`` gives the
mean recorded value. A frame's noise floor is then the noise's, not a toe in G that the
radiance of every shadow has to follow.

``LinearCRF`` is the response of a sensor whose frames are its raw, linear read-out, black level
removed (what a DAVIS's APS frames are meant to be): G(x) = min(e^(x + g), 1) per channel, only
its gain g learned. Its shape known, the frames hold the field's log contrast too (a field whose
log radiance is the truth's times k fits no line through the origin for k != 1), where through
a learned G a field k times the truth's fits frames of one exposure as well. They hold it
loosely: clipped and 8-bit-dark pixels say little, and a threshold learned beside it
(TrainConfig.event_threshold_learned) still follows the events (docs/benchmarks.md, "A sensor
with a linear response")."""

from __future__ import annotations

import math
from statistics import NormalDist

import torch
import torch.nn.functional as F
from torch import nn


def _inv_softplus(y: float) -> torch.Tensor:
    return torch.log(torch.expm1(torch.tensor(y)))


# a standard normal's quantiles at the midpoints of 16 equally likely bins: the mean of a
# function of the noise is the plain mean over them. Against 4e5 Monte Carlo draws through the
# initial CRF they are within 0.0014 LDR at every exposure; Gauss-Hermite's 12 nodes were off
# by 0.011 near zero exposure, where the clip at zero puts a kink in the integrand
_Z = [NormalDist().inv_cdf((k + 0.5) / 16) for k in range(16)]
READ_NOISE_START = 0.02  # the learned noise std's start, in exposure units (G(0) = 0.5 at 1)


class CRF(nn.Module):
    channels: int

    def __init__(
        self, hidden: int = 32, monotone: bool = True, channels: int = 3, read_noise: bool = False
    ) -> None:
        super().__init__()
        self.monotone = monotone
        self.read_noise = read_noise
        self.channels = channels
        if read_noise:  # ln of the noise std per channel, in exposure (e^ln_exposure) units
            self.ln_noise = nn.Parameter(torch.full((channels,), math.log(READ_NOISE_START)))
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
        g = torch.sigmoid((h * w2).sum(-1) + self.b2)
        if not self.read_noise:
            return g
        reach = (w2 * torch.sign(w1)).sum(-1)  # [C]
        lo, hi = torch.sigmoid(self.b2 - reach), torch.sigmoid(self.b2 + reach)  # limits at -+inf
        return (g - lo) / (hi - lo)

    def observed(self, ln_exposure: torch.Tensor) -> torch.Tensor:
        """The mean LDR value [N, C] a frame records at ln_exposure [N, C]: G itself, or with
        ``read_noise`` E_n[G(ln max(e^ln_exposure + n, 0))] over n ~ N(0, std_c^2) (16
        equally likely quantiles; G(ln 0) = 0)."""
        if not self.read_noise:
            return self(ln_exposure)
        z = torch.as_tensor(_Z, dtype=ln_exposure.dtype, device=ln_exposure.device)
        x = ln_exposure.exp()[..., None] + self.ln_noise.exp()[:, None] * z  # [N, C, K]
        k = z.shape[0]
        flat = x.clamp(min=1e-30).log().permute(0, 2, 1).reshape(-1, x.shape[1])  # [N K, C]
        g = self(flat).reshape(x.shape[0], k, x.shape[1])  # [N, K, C]
        return g.mean(1)

    @torch.no_grad()
    def curve(self, ln_exposure: torch.Tensor) -> torch.Tensor:
        """Sample the response: ln_exposure [K] -> [K, C]."""
        c = self.b2.shape[0]
        return self(ln_exposure[:, None].expand(-1, c))


class LinearCRF(nn.Module):
    """A linear sensor's response, clipped at white: ln_exposure [N, C] -> min(e^(ln_exposure +
    g_c), 1), g_c the learned log gain of channel c (starts at ln 0.5: G(0) = 0.5, as L_u
    asks). Where it clips, the gradient passes as if it did not, so that a pixel rendered
    above white where its frame is not gets pulled down (clipped frame values ask for "at least
    white", which the clip gives at no cost). Interface as ``CRF``'s; no read-noise model."""

    def __init__(self, channels: int = 3) -> None:
        super().__init__()
        self.channels = channels
        self.ln_gain = nn.Parameter(torch.full((channels,), math.log(0.5)))

    def forward(self, ln_exposure: torch.Tensor) -> torch.Tensor:
        y = torch.exp(ln_exposure + self.ln_gain)
        return y.detach().clamp(max=1.0) + (y - y.detach())  # the clip's value, the line's slope

    def observed(self, ln_exposure: torch.Tensor) -> torch.Tensor:
        """The LDR value a frame records: G itself (no noise model)."""
        return self(ln_exposure)

    @torch.no_grad()
    def curve(self, ln_exposure: torch.Tensor) -> torch.Tensor:
        """Sample the response: ln_exposure [K] -> [K, C]."""
        return self(ln_exposure[:, None].expand(-1, self.channels))


def build_crf(
    model: str, hidden: int = 32, monotone: bool = True, read_noise: bool = False
) -> CRF | LinearCRF:
    """TrainConfig.crf_model's response: "learned" (``CRF``) or "linear" (``LinearCRF``)."""
    if model == "linear":
        return LinearCRF()
    return CRF(hidden, monotone, read_noise=read_noise)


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
    s = torch.linspace(lo, hi, n, device=crf_device(crf))
    g = crf(s[:, None].expand(-1, crf.channels))
    return log_convexity(torch.log(g.clamp(min=1e-6)), (hi - lo) / (n - 1))


def crf_device(crf: nn.Module) -> torch.device:
    """The device a response's parameters are on."""
    return next(crf.parameters()).device


def monotonicity(curve: torch.Tensor) -> float:
    """Fraction of consecutive steps of a sampled curve [K, C] that do not decrease."""
    d = curve[1:] - curve[:-1]
    return float((d >= -1e-7).float().mean())
