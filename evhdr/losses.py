"""The three losses of the paper (Eqs. 9-11), as means over the batch."""

from __future__ import annotations

import math
from collections.abc import Callable

import torch
from torch import nn

from evhdr.crf import CRF, LinearCRF, crf_device

UNIT_LEVEL = 0.5  # G(0), the LDR level of unit exposure: the midpoint of the pixel range


def event_loss(
    log_r_i: torch.Tensor,
    log_r_j: torch.Tensor,
    channel: torch.Tensor | None,
    counts: torch.Tensor,
    theta: float,
    expected_count: bool = False,
    weight: torch.Tensor | None = None,
    reading: Callable[[torch.Tensor], torch.Tensor] | None = None,
    scale: torch.Tensor | None = None,
) -> torch.Tensor:
    """L_e: (ln R_j - ln R_i - theta * count)^2 on each pixel's own Bayer channel, in
    log-radiance units, as the brief states it ("accumulated events supervise the
    log-difference") and the authors' code computes it. The paper's Eq. 9 compares counts,
    (count - (ln R_j - ln R_i) / theta)^2, which is this divided by theta^2: at theta = 0.3 an
    11x heavier L_e beside L_c, measured worse here (173x130, 1250 steps, HDR PSNR on 3000
    pixels of 4 training views: desk 22.49 vs 21.11 dB, studio 23.63 vs 23.72 dB).
    log_r_* [B, 3] rendered log radiance from the two poses, channel [B] (0 R, 1 G, 2 B; None
    for a mono sensor, whose events supervise all three channels alike), counts [B] signed
    event counts. Zero-count pixels are supervised too (unlike the authors'
    code, which masks them out): no event says the log radiance moved by less than theta.
    With ``expected_count``, theta x count is compared with ``expected_event_change(d)``
    instead of the rendered change d itself, and with ``reading`` (an ``EventReading``) with
    ``reading(d)``; ``weight`` [B] weighs each sample (see ``train.draw_weights``). With
    ``scale`` (a 0-d tensor, ``ThresholdScale.factor()``) a count reads scale x theta and the
    loss is divided by scale^2, so that it is measured in the learned threshold's units: in
    theta's, shrinking every change and the threshold together would shrink the residuals of
    the counts' rounding with them, a gain the frames can hardly refuse."""
    if channel is None:  # a mono sensor: each pixel's events saw the grey radiance, all three
        d = log_r_j - log_r_i  # [B, 3]
        counts = counts[:, None]
        weight = None if weight is None else weight[:, None]
    else:
        rows = torch.arange(log_r_i.shape[0], device=log_r_i.device)
        d = log_r_j[rows, channel] - log_r_i[rows, channel]
    if scale is not None:
        theta = theta * scale
    if reading is not None:
        d = reading(d)
    elif expected_count:
        d = expected_event_change(d, theta)
    r2 = (d - theta * counts).pow(2)
    loss = (r2 if weight is None else weight * r2).mean()
    return loss if scale is None else loss / scale.pow(2)


def expected_event_change(d: torch.Tensor, theta: float | torch.Tensor) -> torch.Tensor:
    """theta x the mean signed event count of a pixel whose log radiance moves by d (log
    units) over a window, when its reference level sits at an offset uniform within
    +-theta at the window's start: d / 2 for |d| < theta, d -+ theta / 2 beyond. A change
    below one threshold shows only when the offset lies near one, and a larger change loses
    half a threshold on average. Shapes as d's."""
    return d - torch.sign(d) * torch.clamp(d.abs(), max=theta) / 2


class EventReading(nn.Module):
    """A learned reading of the events: theta x the mean signed count of a pixel whose log
    radiance moves by d over a pair, g(d) = d - a tanh(d / b) (log units; odd, increasing).
    a in (0, theta) is what a large change loses (the reference lags the level by a constant
    share of a threshold), 1 - a / b in (0, 1) the slope at small changes (a change below a
    threshold shows as events only where the reference sat near one). How short a recording
    reads its changes depends on its motion (how often a pixel turns, how long it sat still),
    so the two numbers are learned with the field: where the frames see a pixel they fix its
    change, and the slope of 1 at large changes keeps g from taking over the field's log
    scale. Starts at a = theta / 2 and the small-change slope ``start_slope``: 0.5 is
    ``expected_event_change``, smoothed; near 1 it starts near the plain count."""

    def __init__(self, theta: float, start_slope: float = 0.5) -> None:
        super().__init__()
        if not 0 < start_slope < 1:
            raise ValueError(f"start_slope must lie in (0, 1), not {start_slope}")
        self.theta = theta
        self.raw_loss = nn.Parameter(torch.zeros(()))  # sigmoid: a / theta
        # sigmoid: a / b = 1 - the small-change slope
        self.raw_ratio = nn.Parameter(torch.tensor(math.log((1 - start_slope) / start_slope)))

    def constants(self) -> tuple[torch.Tensor, torch.Tensor]:
        """(a, b) in log units."""
        a = self.theta * torch.sigmoid(self.raw_loss)
        return a, a / torch.sigmoid(self.raw_ratio)

    def forward(self, d: torch.Tensor) -> torch.Tensor:
        a, b = self.constants()
        return d - a * torch.tanh(d / b)

    def summary(self) -> dict[str, float]:
        """The learned reading in thresholds: "large_loss" a / theta, "small_slope" 1 - a / b."""
        a, b = (float(x.detach()) for x in self.constants())
        return {"large_loss": a / self.theta, "small_slope": 1.0 - a / b}


class ThresholdScale(nn.Module):
    """The sensor's mean contrast threshold as a learned multiple s of the theta it was sliced
    with: L_e reads a count as s theta, in units of s (``event_loss``'s scale). With frames
    of one exposure the threshold's scale is not observable (a field whose log radiance is
    the truth's times k, seen through a CRF stretched by 1 / k, fits the frames as well, so
    the events' theta sets the field's log contrast); frames at exposures that differ tell
    it, because an exposure step of ln 2 moves the CRF's input by ln 2 whatever the field's
    scale. s starts at 1 and stays within [1 / MAX_FACTOR, MAX_FACTOR]."""

    MAX_FACTOR = 3.0

    def __init__(self) -> None:
        super().__init__()
        self.raw = nn.Parameter(torch.zeros(()))  # ln s / ln MAX_FACTOR = tanh(raw)

    def factor(self) -> torch.Tensor:
        """s, the threshold over the theta given."""
        return torch.exp(math.log(self.MAX_FACTOR) * torch.tanh(self.raw))

    def summary(self, theta: float) -> dict[str, float]:
        """ "theta": the learned threshold s theta (log units), "factor": s."""
        s = float(self.factor().detach())
        return {"theta": s * theta, "factor": s}


class PolarityBalance(nn.Module):
    """The ratio r of a sensor's OFF contrast threshold to its ON one, learned with the field,
    their mean held at theta (the scale the frames and theta fix): a pair's n_on ON and n_off
    OFF events read theta (2 n_on - 2 r n_off) / (1 + r), not theta (n_on - n_off). A DAVIS's
    biases set the two thresholds apart, and then a pixel swung up and back down ends with a
    net count although its level is back where it was; the frames, and the static scene seen
    from many poses, say how far apart. r starts at 1 (the plain count) and stays within
    [1 / MAX_RATIO, MAX_RATIO]."""

    MAX_RATIO = 4.0

    def __init__(self) -> None:
        super().__init__()
        self.raw = nn.Parameter(torch.zeros(()))  # ln r / ln MAX_RATIO = tanh(raw)

    def ratio(self) -> torch.Tensor:
        """r = the OFF threshold over the ON threshold."""
        return torch.exp(math.log(self.MAX_RATIO) * torch.tanh(self.raw))

    def forward(self, counts: torch.Tensor, total: torch.Tensor) -> torch.Tensor:
        """counts [B] signed (n_on - n_off), total [B] n_on + n_off -> [B] the log change the
        events read, in units of theta."""
        r = self.ratio()
        n_on, n_off = (total + counts) / 2, (total - counts) / 2
        return 2 * (n_on - r * n_off) / (1 + r)

    def summary(self) -> dict[str, float]:
        """ "off_over_on": the learned r."""
        return {"off_over_on": float(self.ratio().detach())}


def frame_loss(
    pred_ldr: torch.Tensor, target_ldr: torch.Tensor, clip_level: float | None = None
) -> torch.Tensor:
    """L_c: MSE between rendered and recorded LDR colour [R, 3]. With ``clip_level``, a
    recorded value at or above it is clipped (saturated): it only says the pixel was at least
    that bright, so there a prediction costs only its shortfall to the level."""
    r = pred_ldr - target_ldr
    if clip_level is not None:
        clipped = target_ldr >= clip_level
        r = torch.where(clipped, torch.clamp(pred_ldr - clip_level, max=0.0), r)
    return r.pow(2).mean()


def unit_exposure_loss(crf: CRF | LinearCRF, c0: float = UNIT_LEVEL) -> torch.Tensor:
    """L_u: (G(0) - C0)^2 per channel, C0 the midpoint of the pixel range."""
    zero = torch.zeros(1, crf.channels, device=crf_device(crf))
    return (crf(zero) - c0).pow(2).mean()
