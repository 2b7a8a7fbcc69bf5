"""Volume rendering (the paper's Eq. 2) with stratified samples inside the field's box, and an
occupancy grid that skips empty space (the field is evaluated only at occupied samples).

Shapes: R rays, S samples per ray. Densities and sample lengths share one length unit (the
model's scene unit, evhdr/model.py); points handed to the field are normalised to its box,
[-1, 1]^3."""

from __future__ import annotations

import torch


def ray_box(
    o: torch.Tensor, d: torch.Tensor, lo: torch.Tensor, hi: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """Entry and exit distances [R] of rays (o, d [R, 3]) through the box [lo, hi]; exit <=
    entry for a miss."""
    inv = 1.0 / torch.where(d.abs() < 1e-9, torch.full_like(d, 1e-9), d)
    t1, t2 = (lo - o) * inv, (hi - o) * inv
    return torch.minimum(t1, t2).amax(-1), torch.maximum(t1, t2).amin(-1)


def stratified_samples(
    near: torch.Tensor, far: torch.Tensor, n: int, generator: torch.Generator | None = None
) -> torch.Tensor:
    """[R, n] sorted distances, one uniform draw in each of n equal bins of [near, far]
    (bin centres when generator is None)."""
    u = torch.linspace(0, 1, n + 1, dtype=near.dtype, device=near.device)
    left, width = u[:-1], u[1:] - u[:-1]
    if generator is None:
        jitter = torch.full((near.shape[0], n), 0.5, dtype=near.dtype, device=near.device)
    else:
        jitter = torch.rand((near.shape[0], n), generator=generator, dtype=near.dtype).to(
            near.device
        )
    frac = left + jitter * width
    return near[:, None] + (far - near)[:, None] * frac


def weights(sigma: torch.Tensor, delta: torch.Tensor) -> torch.Tensor:
    """Eq. 2's sample weights T_k * alpha_k [R, S] from density sigma [R, S] (1/length unit) and
    sample lengths delta [R, S] (the same length unit)."""
    alpha = 1.0 - torch.exp(-sigma * delta)
    trans = torch.cumprod(torch.cat([torch.ones_like(alpha[:, :1]), 1.0 - alpha + 1e-10], -1), -1)
    return alpha * trans[:, :-1]


def composite(
    sigma: torch.Tensor,
    radiance: torch.Tensor,
    delta: torch.Tensor,
    w: torch.Tensor | None = None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Quadrature of Eq. 2: sigma [R, S] (1/length unit), radiance [R, S, 3] (linear), delta
    [R, S] (length units) -> rendered radiance [R, 3] and weights [R, S] (pass ``w`` when the
    weights are already computed from the same sigma and delta)."""
    w = weights(sigma, delta) if w is None else w
    return (w[..., None] * radiance).sum(1), w


def distortion_loss(w: torch.Tensor, s: torch.Tensor) -> torch.Tensor:
    """Mip-NeRF 360's distortion loss, mean over rays: weights w [R, S] at sample positions s
    [R, S] normalised to [0, 1] along each ray (S equal bins). Small when a ray's weight sits
    in one compact interval (a surface), large when it is spread (fog, floaters):
    sum_ij w_i w_j |s_i - s_j| + (1/3) sum_i w_i^2 / S, the double sum in O(S) with prefix
    sums."""
    cw = torch.cumsum(w, -1) - w  # weight before each sample
    cws = torch.cumsum(w * s, -1) - w * s
    pair = 2 * (w * (s * cw - cws)).sum(-1)
    own = (w * w).sum(-1) / (3 * w.shape[-1])
    return (pair + own).mean()


def composite_reference(sigma, radiance, delta):
    """Slow, obviously correct twin of composite: loops over rays and samples."""
    R, S = sigma.shape
    out = torch.zeros(R, 3, dtype=radiance.dtype)
    weights = torch.zeros(R, S, dtype=sigma.dtype)
    for r in range(R):
        t = torch.tensor(1.0, dtype=sigma.dtype)
        for s in range(S):
            a = 1 - torch.exp(-sigma[r, s] * delta[r, s])
            weights[r, s] = a * t
            out[r] = out[r] + a * t * radiance[r, s]
            t = t * (1 - a + 1e-10)
    return out, weights


class OccupancyGrid:
    """A res^3 boolean grid over the field's box: a cell is occupied when its density, probed at
    a few jittered points, could make a sample visibly opaque."""

    def __init__(self, res: int = 64, device: str | torch.device = "cpu") -> None:
        self.res = res
        self.occupied = torch.ones(res, res, res, dtype=torch.bool, device=device)

    @torch.no_grad()
    def update(
        self,
        density_fn,
        step_size: float,
        threshold: float = 0.01,
        generator: torch.Generator | None = None,
        chunk: int = 65536,
    ) -> float:
        """Re-evaluate every cell; returns the occupied fraction. ``step_size`` is a sample's
        length in the density's length unit, so its opacity is alpha = 1 - exp(-sigma * step)."""
        r = self.res
        idx = torch.stack(torch.meshgrid(*[torch.arange(r)] * 3, indexing="ij"), -1).reshape(-1, 3)
        occ = torch.zeros(r**3, dtype=torch.bool)
        for _ in range(2):
            jit = torch.rand(idx.shape, generator=generator)
            x = ((idx + jit) / r * 2 - 1).to(self.occupied.device)
            for a in range(0, len(x), chunk):
                sig = density_fn(x[a : a + chunk]).cpu()
                occ[a : a + chunk] |= (1 - torch.exp(-sig * step_size)) > threshold
        grid = occ.view(r, r, r).float()[None, None]
        grid = torch.nn.functional.max_pool3d(grid, 3, stride=1, padding=1)[0, 0] > 0  # dilate
        self.occupied = grid.to(self.occupied.device)
        return float(self.occupied.float().mean())

    def lookup(self, x: torch.Tensor) -> torch.Tensor:
        """x [..., 3] in [-1, 1] -> bool [...]."""
        i = ((x + 1) * 0.5 * self.res).long().clamp(0, self.res - 1)
        return self.occupied[i[..., 0], i[..., 1], i[..., 2]]
