"""EvHDR-NeRF: the HDR field F rendered along rays, and the CRF G on top.

World units are those of the poses, which are arbitrary (COLMAP's are whatever its
reconstruction came out at). The field's box (``aabb``) and the depth range come from the
dataset; points are normalised to [-1, 1]^3 before the field sees them, and densities are per
*scene unit*, ``far / REFERENCE_FAR`` world units, so that a pose scale changes nothing: the same
scene with its poses in metres or in COLMAP's units (22x larger on the default recording) trains
and renders alike. Without it the density defaults, which were measured on the simulator's
metre poses, meant a 22x more opaque start in COLMAP units, and the default pipeline came out
6.5 dB below the same data on the simulator's poses."""

from __future__ import annotations

import torch
from torch import nn

from evhdr.crf import CRF, LinearCRF
from evhdr.fields import MLPField, TensorVMField
from evhdr.render import OccupancyGrid, composite, ray_box, stratified_samples, weights

RADIANCE_EPS = 1e-6  # floor inside ln R (radiance units)
# How far (in ln units) the field's log radiance may reach either side of its centre (the
# median exposure's mid-grey, ``build_model``) before it is rendered: e^30 = 1e13, 260 dB each
# way, where a DAVIS346's events span about 120 dB and its frames about 56. Nothing in a
# recording pins a region the frames clip and the events never see, so a field trained
# without events there drifts up without bound (frames-only on over-exposed desk: ln R 64
# above the centre by step 5000) until exp overflows float32 (e^88.7) and the loss turns NaN
# (step 8001 of 10000; studio 8145; session 72). The bound stops the overflow only: ``bounded``.
LOG_RADIANCE_SPAN = 30.0
# far bound of the built-in scenes (metres, about 4.6 for both): one scene unit is this fraction
# of a scene's far bound, so the density defaults keep the meaning they were measured with
REFERENCE_FAR = 4.6
# what a checkpoint's weights mean; a checkpoint of another format is refused, not misread
# (1: densities per world unit; 2: per scene unit)
MODEL_FORMAT = 2


class EvHDRModel(nn.Module):
    def __init__(
        self,
        field: nn.Module,
        aabb: torch.Tensor,
        near: float,
        far: float,
        n_samples: int = 96,
        crf: CRF | LinearCRF | None = None,
        occupancy_res: int = 64,
        reading: nn.Module | None = None,
        balance: nn.Module | None = None,
        log_radiance_centre: float = 0.0,
        threshold: nn.Module | None = None,
    ) -> None:
        super().__init__()
        # ln R is rendered within log_radiance_centre +- LOG_RADIANCE_SPAN (not in the state
        # dict: build_model derives it from the dataset, so checkpoints keep their format)
        self.log_radiance_centre = float(log_radiance_centre)
        self.field = field
        self.crf = crf or CRF()
        self.reading = reading  # TrainConfig.event_reading_learned's losses.EventReading
        self.balance = balance  # TrainConfig.event_polarity_balance's losses.PolarityBalance
        self.threshold = threshold  # TrainConfig.event_threshold_learned's ThresholdScale
        self.register_buffer("aabb", aabb.float())  # [2, 3] world
        self.near, self.far, self.n_samples = near, far, n_samples
        self.unit = far / REFERENCE_FAR  # world units per scene unit (densities are per scene unit)
        self.grid = OccupancyGrid(occupancy_res)
        self.use_grid = False
        self.weight_threshold = 1e-4  # samples weighing less get no radiance evaluation

    def normalise(self, x: torch.Tensor) -> torch.Tensor:
        lo, hi = self.aabb
        return (x - lo) / (hi - lo) * 2 - 1

    def render_rays(
        self, o: torch.Tensor, d: torch.Tensor, generator: torch.Generator | None = None
    ) -> dict[str, torch.Tensor]:
        """o, d [R, 3] -> radiance [R, 3] (linear HDR), log_radiance [R, 3], opacity [R],
        depth [R], weights [R, S], s [R, S] (sample positions along the ray, 0 to 1)."""
        lo, hi = self.aabb
        t0, t1 = ray_box(o, d, lo, hi)
        t0 = t0.clamp(min=self.near)
        t1 = torch.minimum(t1, torch.full_like(t1, self.far))
        t1 = torch.maximum(t1, t0 + 1e-4)
        t = stratified_samples(t0, t1, self.n_samples, generator)  # [R, S]
        # sample lengths in scene units; the last sample absorbs what is left: the far bound
        # acts as an opaque backdrop
        delta = torch.cat([t[:, 1:] - t[:, :-1], torch.full_like(t[:, :1], 1e10)], -1) / self.unit
        x = self.normalise(o[:, None] + t[..., None] * d[:, None])  # [R, S, 3]
        R, S = t.shape
        keep = (
            self.grid.lookup(x)
            if self.use_grid
            else torch.ones(R, S, dtype=torch.bool, device=o.device)
        )
        dirs = d[:, None].expand(R, S, 3)
        if hasattr(self.field, "radiance"):
            sigma, logr, w = self._two_pass(x, dirs, keep, delta)
        else:
            sigma = torch.zeros(R, S, dtype=o.dtype, device=o.device)
            logr = torch.zeros(R, S, 3, dtype=o.dtype, device=o.device)
            if keep.any():
                s, lr = self.field(x[keep], dirs[keep])
                sigma = sigma.index_put((keep,), s)
                logr = logr.index_put((keep,), lr)
            w = None
        logr = bounded(logr, self.log_radiance_centre, LOG_RADIANCE_SPAN)
        rad, w = composite(sigma, torch.exp(logr), delta, w=w)
        opacity = w[:, :-1].sum(-1)  # before the backdrop
        return {
            "radiance": rad,
            "log_radiance": torch.log(rad + RADIANCE_EPS),
            "opacity": opacity,
            "depth": (w * t).sum(-1),
            "weights": w,  # [R, S]
            "s": (t - t0[:, None]) / (t1 - t0)[:, None],  # [R, S] in [0, 1] along the ray
        }

    def _two_pass(
        self, x: torch.Tensor, dirs: torch.Tensor, keep: torch.Tensor, delta: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Density at every kept sample, radiance only where the sample's weight can show
        (TensoRF's appearance mask): x, dirs [R, S, 3], keep [R, S] -> sigma [R, S],
        log radiance [R, S, 3], weights [R, S]."""
        R, S = keep.shape
        sigma = torch.zeros(R, S, dtype=x.dtype, device=x.device)
        if keep.any():
            sigma = sigma.index_put((keep,), self.field.density(x[keep]))
        w = weights(sigma, delta)
        show = w.detach() > self.weight_threshold
        logr = torch.zeros(R, S, 3, dtype=x.dtype, device=x.device)
        if show.any():
            logr = logr.index_put((show,), self.field.radiance(x[show], dirs[show]))
        # a skipped sample takes its ray's mean shown log radiance (no gradient), so the density
        # gradient in front of a surface is not biased by an arbitrary stand-in colour
        ws = (w.detach() * show)[..., None]
        fill = (ws * logr.detach()).sum(1) / ws.sum(1).clamp(min=1e-12)  # [R, 3]
        logr = torch.where(show[..., None], logr, fill[:, None, :])
        return sigma, logr, w

    def ldr(
        self, log_radiance: torch.Tensor, exposure_s: torch.Tensor, eexp: torch.Tensor
    ) -> torch.Tensor:
        """I_LDR = G(ln R + ln dt + ln E_exp): log_radiance [R, 3], exposure_s [R], eexp [R]."""
        return self.crf(self.log_exposure(log_radiance, exposure_s, eexp))

    @staticmethod
    def log_exposure(
        log_radiance: torch.Tensor, exposure_s: torch.Tensor, eexp: torch.Tensor
    ) -> torch.Tensor:
        """G's input [R, 3]: ln R + ln dt + ln E_exp (shapes as ``ldr``'s)."""
        ln_eexp = torch.log(eexp.clamp(min=1e-6))
        return log_radiance + torch.log(exposure_s)[:, None] + ln_eexp[:, None]

    def update_grid(self, generator: torch.Generator | None = None) -> float:
        step = (self.far - self.near) / self.n_samples / self.unit  # a sample, scene units
        frac = self.grid.update(self.field.density, step, generator=generator)
        self.use_grid = True
        return frac


def build_field(
    kind: str, log_radiance_bias: float, res: int = 128, viewdirs: bool = False
) -> nn.Module:
    if kind == "tensorf":
        return TensorVMField(res=res, viewdirs=viewdirs, log_radiance_bias=log_radiance_bias)
    if kind == "mlp":
        return MLPField(log_radiance_bias=log_radiance_bias)
    raise ValueError(f"unknown field {kind!r}: tensorf or mlp")


def bounded(x: torch.Tensor, centre: float, span: float) -> torch.Tensor:
    """``x`` clamped to centre +- span in the forward pass, its gradient passed through as if
    unclamped (straight through), so a value beyond the bound still feels what would bring it
    back. Inside the bound it is ``x`` exactly, values and gradients."""
    return x + (x.clamp(centre - span, centre + span) - x).detach()
