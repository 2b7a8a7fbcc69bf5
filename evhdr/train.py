"""Training: sample event pairs, render both rays, apply L_e, L_c (both rays) and L_u.

Each step draws its batch from a generator seeded by (seed, step), so a run resumed from a
checkpoint takes the same steps as an uninterrupted one."""

from __future__ import annotations

import json
import math
import os
import time
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

import torch
import yaml

from calibrate.poses import PoseSet
from capture.errors import EvhdrError
from evhdr.config import TrainConfig
from evhdr.crf import build_crf, crf_log_convexity
from evhdr.data import TrainData, frustum_aabb, load_dataset
from evhdr.losses import (
    EventReading,
    PolarityBalance,
    ThresholdScale,
    event_loss,
    frame_loss,
    unit_exposure_loss,
)
from evhdr.model import MODEL_FORMAT, EvHDRModel, build_field
from evhdr.rays import pixel_rays
from evhdr.render import distortion_loss

CHECKPOINT = "checkpoint.pt"


def exposures_differ(data: TrainData, frames) -> bool:
    """Whether the exposures of ``frames`` (ids) span more than 10%: enough for the frames to
    tell a contrast threshold's scale (TrainConfig.event_threshold_learned)."""
    e = data.exposure_s[sorted(frames)]
    return bool(e.max() > 1.1 * e.min())


def pick_device(name: str) -> torch.device:
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name == "cuda" and not torch.cuda.is_available():
        raise EvhdrError("device cuda was asked for but no CUDA GPU is available.")
    return torch.device(name)


def build_model(cfg: TrainConfig, data: TrainData) -> EvHDRModel:
    near, far = data.depth_range
    aabb = frustum_aabb(data.K, data.c2w, data.width, data.height, far)
    bias = -math.log(float(data.exposure_s.median()))  # G's input starts near 0: mid-grey
    res = cfg.grid_res_start if cfg.upsample_at else cfg.grid_res
    field = build_field(cfg.field, bias, res, cfg.viewdirs)
    crf = build_crf(cfg.crf_model, cfg.crf_hidden, cfg.crf_monotone, cfg.frame_read_noise)
    reading = None
    if cfg.event_reading_learned:
        reading = EventReading(cfg.theta or data.theta, cfg.event_reading_start_slope)
    balance = PolarityBalance() if cfg.event_polarity_balance and cfg.w_event > 0 else None
    learned = cfg.event_threshold_learned and cfg.w_event > 0 and cfg.w_frame > 0
    threshold = ThresholdScale() if learned else None
    occ = max(cfg.occupancy_res, 8)
    return EvHDRModel(
        field, aabb, near, far, cfg.n_samples, crf, occ, reading, balance, bias, threshold
    )


def make_optimizer(cfg: TrainConfig, model: EvHDRModel) -> torch.optim.Optimizer:
    grid = [p for n, p in model.named_parameters() if ".planes." in n or ".lines." in n]
    ids = {id(p) for p in grid}
    rest = [p for p in model.parameters() if id(p) not in ids]
    groups = [{"params": rest, "lr": cfg.lr_start, "base": cfg.lr_start}]
    if grid:
        groups.append({"params": grid, "lr": cfg.grid_lr, "base": cfg.grid_lr})
    return torch.optim.Adam(groups, betas=(0.9, 0.99))


def grid_resolution(cfg: TrainConfig, step: int) -> int:
    """tensorf resolution at a step: geometric growth from grid_res_start to grid_res."""
    if not cfg.upsample_at:
        return cfg.grid_res
    k = sum(step >= s for s in cfg.upsample_at)
    n = len(cfg.upsample_at)
    return int(round(cfg.grid_res_start * (cfg.grid_res / cfg.grid_res_start) ** (k / n)))


def event_weight(cfg: TrainConfig, step: int, w_event: float) -> float:
    """L_e's weight at a step: ``w_event`` (the run's, see Trainer.w_event) ramped in over
    event_warmup."""
    a, b = cfg.event_warmup
    if step >= b:
        return w_event
    return 0.0 if step < a else w_event * (step - a) / max(b - a, 1)


def level_factor(level: float, full_level: float) -> float:
    """min(1, level / full_level)^2: how much of a weight a run whose training frames have mean
    LDR ``level`` keeps, when that weight is balanced against L_c, whose pull on the field
    grows with the square of the frames' level (the CRF's slope follows the level). It never
    raises a weight."""
    return min(1.0, level / full_level) ** 2


TIME_GRACE = 0.05  # the share of a wall-time budget that the clock's share of the run leaves out


def progress(cfg: TrainConfig, step: int, elapsed_s: float) -> float:
    """How far through its budget a run is, in [0, 1]: the larger of the step fraction and,
    with a wall-time budget, the time fraction (so the lr has decayed when either runs out).

    The time fraction counts from TIME_GRACE of the budget on: (t - grace) / (1 - grace), t =
    elapsed / budget. The first steps' time is mostly start-up (the first checkpoint and pass);
    where the bare t outran the step fraction there by a few hundredths of a second it set one
    step's lr, and runs that end on their steps landed apart (the default pipeline, 31.59-31.75
    dB). With the grace a run with that time to spare follows its steps and repeats exactly."""
    f = step / max(cfg.iters, 1)
    if cfg.minutes:
        t = elapsed_s / (cfg.minutes * 60)
        f = max(f, (t - TIME_GRACE) / (1 - TIME_GRACE))
    return min(f, 1.0)


def set_lr(opt: torch.optim.Optimizer, cfg: TrainConfig, frac: float) -> None:
    """Exponential decay from lr to lr_final over the run; frac from ``progress``."""
    f = (cfg.lr_end / cfg.lr_start) ** frac
    for g in opt.param_groups:
        g["lr"] = g["base"] * f


@dataclass
class Batch:
    o: torch.Tensor  # [2B, 3] rays of frame i then frame j
    d: torch.Tensor
    target: torch.Tensor  # [2B, 3] LDR
    exposure_s: torch.Tensor  # [2B]
    eexp: torch.Tensor  # [2B]
    channel: torch.Tensor  # [B]
    counts: torch.Tensor  # [B]
    # p_j - p_i: the change of the pixel's last event polarity between the pair's frames [B]
    # (TrainConfig.event_polarity_offset); None where the dataset lacks inter/last_polarity
    polarity_step: torch.Tensor | None = None
    # ON + OFF events of each sample's pair at its pixel [B] (TrainConfig.event_threshold_sigma);
    # None where the dataset lacks inter/event_total
    event_total: torch.Tensor | None = None
    window_s: torch.Tensor | None = None  # [B] each sample's pair's frame interval, seconds
    # event_anchor: the M rays L_e needs beyond the frames' [M, 3], and for each of its 2B
    # ends the index of its ray in (the frames' 2B rays, then these M) [2B]
    o_e: torch.Tensor | None = None
    d_e: torch.Tensor | None = None
    e_index: torch.Tensor | None = None


def event_pixels(data: TrainData, pair_ids: torch.Tensor) -> torch.Tensor:
    """Where the training pairs have events: flat indices slot * H * W + pixel [M] (int64),
    slot indexing ``pair_ids``, over valid pixels with a nonzero count."""
    hit = (data.counts[pair_ids] != 0) & data.valid[None]
    return torch.nonzero(hit.reshape(-1))[:, 0]


def sample_batch(
    data: TrainData,
    pair_ids: torch.Tensor,
    pixels: torch.Tensor,
    events: torch.Tensor,
    n: int,
    event_share: float,
    g: torch.Generator,
    use_eexp: bool,
    anchors: PoseSet | None = None,
) -> Batch:
    """n (pair, pixel) samples: a share event_share of them drawn from ``events`` (see
    ``event_pixels``), the rest uniformly over training pairs and valid pixels. With
    ``anchors`` (the training frames' poses), L_e's rays are at ``anchor_times`` instead, at
    poses interpolated between the training frames: the batch carries those that are not a
    frame's ray already."""
    ne = int(round(event_share * n)) if len(events) else 0
    k = pair_ids[torch.randint(len(pair_ids), (n - ne,), generator=g)]
    pix = pixels[torch.randint(len(pixels), (n - ne,), generator=g)]
    if ne:
        e = events[torch.randint(len(events), (ne,), generator=g)]
        hw = data.height * data.width
        k, pix = torch.cat([k, pair_ids[e // hw]]), torch.cat([pix, e % hw])
    v, u = pix // data.width, pix % data.width
    fi, fj = data.pairs[k, 0], data.pairs[k, 1]
    f = torch.cat([fi, fj])
    uu, vv = torch.cat([u, u]), torch.cat([v, v])
    o, d = pixel_rays(data.K, data.c2w[f], uu, vv)
    eexp = data.eexp[f, vv, uu] if use_eexp else torch.ones(2 * n)
    b = Batch(
        o,
        d,
        data.frames[f, vv, uu],
        data.exposure_s[f],
        eexp,
        data.channel[v, u],
        data.counts[k, v, u].float(),
    )
    if data.last_polarity is not None:
        lp = data.last_polarity
        b.polarity_step = (lp[fj, v, u] - lp[fi, v, u]).float()
    if data.event_total is not None:
        b.event_total = data.event_total[k, v, u].float()
    ts = torch.from_numpy(data.timestamps_us.astype("int64"))
    b.window_s = (ts[fj] - ts[fi]).double().mul(1e-6).float()
    if anchors is not None:
        t = anchor_times(data, f, vv, uu, int(anchors.timestamps_us[0]))
        moved = t != torch.from_numpy(data.timestamps_us)[f]
        # one event before both frames: the pair says nothing (both ends read one ray, d = 0)
        same = moved[:n] & (t[:n] == t[n:])
        moved &= ~torch.cat([same, same])
        c2w = torch.from_numpy(anchors.at(t[moved])).to(data.c2w.dtype)
        b.o_e, b.d_e = pixel_rays(data.K, c2w, uu[moved], vv[moved])
        b.e_index = torch.arange(2 * n)
        b.e_index[moved] = 2 * n + torch.arange(int(moved.sum()))
        b.e_index[n:][same] = torch.nonzero(same)[:, 0]
    return b


def anchor_times(
    data: TrainData, f: torch.Tensor, v: torch.Tensor, u: torch.Tensor, first_us: int
) -> torch.Tensor:
    """[S] int64 microseconds: when pixel (u, v) last fired before frame f's exposure start
    (``inter/event_age_us``), where that was at or after ``first_us`` (the first training
    frame, so a pose can be interpolated there); the exposure start itself elsewhere. The
    log change between a pair's two anchors is then theta x its count exactly, where between
    the exposure starts it is off by up to a threshold at each end."""
    start = torch.from_numpy(data.timestamps_us)[f]
    age = data.event_age_us[f, v, u].long()
    t = start - age
    return torch.where((age >= 0) & (t >= first_us), t, start)


def event_counts(
    b: Batch, polarity_offset: float, balance: PolarityBalance | None = None
) -> torch.Tensor:
    """[B] the counts L_e reads, in thresholds of mean theta: the signed count, its ON and OFF
    events weighed by ``balance``'s thresholds (TrainConfig.event_polarity_balance), plus
    kappa x (p_j - p_i) (TrainConfig.event_polarity_offset); the plain count without either."""
    counts = b.counts
    if balance is not None:
        dev = balance.raw.device
        counts = balance(counts.to(dev), b.event_total.to(dev))
    if polarity_offset == 0:
        return counts
    return counts + polarity_offset * b.polarity_step.to(counts.device)


def swing_weights(
    counts: torch.Tensor, total: torch.Tensor, sigma: float, theta: float
) -> torch.Tensor:
    """[B] L_e's inverse-variance weights under the thresholds' mismatch
    (TrainConfig.event_threshold_sigma): 1 / (1 + 2 sigma^2 n_on n_off / theta^2), with
    n_on, n_off = (total +- count) / 2 the sample's ON and OFF events, normalised to a mean of
    1 (so L_e keeps its weight beside L_c). counts [B] signed, total [B] ON + OFF."""
    on_off = (total.pow(2) - counts.pow(2)).clamp(min=0) / 4  # n_on x n_off
    w = 1.0 / (1.0 + 2.0 * sigma**2 * on_off / theta**2)
    return w / w.mean()


def noise_weights(window_s: torch.Tensor, rate_hz: float) -> torch.Tensor:
    """[B] L_e's inverse-variance weights under background activity
    (TrainConfig.event_noise_rate_hz): a pair's net count gains a random +-1 for each noise
    event, Poisson at ``rate_hz`` over its window, so its variance grows by rate x window
    (counts^2) beside the count's own reading error, taken as 1/6 count^2 (a uniform share of
    a threshold short at each of the window's two ends, 1/12 each): 1 / (1 + 6 rate window),
    normalised to a mean of 1 (so L_e keeps its weight beside L_c). window_s [B] seconds."""
    w = 1.0 / (1.0 + rate_hz * window_s / (1.0 / 6.0))
    return w / w.mean()


def draw_weights(counts: torch.Tensor, event_share: float, event_fraction: float) -> torch.Tensor:
    """[B] weights that undo ``sample_batch``'s preference for pixels with events: a sample's
    chance to be drawn is (1 - event_share) + event_share / event_fraction where its count is
    nonzero, and 1 - event_share where it is zero (relative to a uniform draw), so weighing by
    its inverse gives L_e's mean as a uniform draw would, while edges are still drawn often.
    ``event_fraction``: the share of the training (pair, pixel) samples that have events."""
    if event_fraction <= 0:
        return torch.ones_like(counts)
    return 1.0 / ((1 - event_share) + event_share * (counts != 0).float() / event_fraction)


SATURATED = 0.98  # an LDR value at or above which a frame's pixel counts as clipped


def clipped_whole(target: torch.Tensor, channel: torch.Tensor, kept: float) -> torch.Tensor:
    """Per-sample L_e weights [B] that give back the whole event weight where a frame is
    clipped: 1 / kept for a sample whose recorded value on its pixel's channel is SATURATED or
    more in either frame, 1 elsewhere. target [2B, 3] LDR (frame i's rows, then frame j's),
    channel [B], kept in (0, 1] the share of w_event that event_follows_level left."""
    n = channel.shape[0]
    rows = torch.arange(n, device=target.device)
    own = torch.stack([target[rows, channel], target[n + rows, channel]])  # [2, B]
    clipped = (own >= SATURATED).any(0)
    return torch.where(clipped, 1.0 / kept, 1.0).to(target.dtype)


def frame_level(data: TrainData, frames: Iterable[int]) -> float:
    """Mean LDR value (0-1) of the given frame indices over the valid pixels."""
    idx = torch.tensor(sorted(frames))
    return float(data.frames[idx][:, data.valid].mean())


def read_checkpoint(path: Path, device: str | torch.device = "cpu") -> dict:
    """A checkpoint written by ``Trainer.save``; one of another model format is refused, since
    this version would misread its weights."""
    state = torch.load(path, map_location=device, weights_only=False)
    found = state.get("model_format", 1)
    if found != MODEL_FORMAT:
        raise EvhdrError(
            f"{path}: trained by another version of evhdr (model format {found}; this one "
            f"reads {MODEL_FORMAT}); train it again."
        )
    return state


class Trainer:
    def __init__(self, dataset: str | Path, out: str | Path, cfg: TrainConfig) -> None:
        self.cfg = cfg
        self.out = Path(out)
        self.data = load_dataset(dataset)
        self.dataset_path = str(dataset)
        if cfg.threads:
            torch.set_num_threads(cfg.threads)
        self.device = pick_device(cfg.device)
        torch.manual_seed(cfg.seed)
        self.model = build_model(cfg, self.data).to(self.device)
        self.opt = make_optimizer(cfg, self.model)
        self.step = 0
        self.elapsed = 0.0
        train = set(cfg.train_frames(self.data.n_frames))
        p = self.data.pairs
        keep = [k for k in range(len(p)) if int(p[k, 0]) in train and int(p[k, 1]) in train]
        if not keep:
            raise EvhdrError(
                f"{dataset}: no inter-frame pair joins two training frames; slice "
                "with even --pair-steps (the default 1,2,4,8,16) when holding out every "
                "other frame."
            )
        self.pair_ids = torch.tensor(keep)
        self.pixels = torch.nonzero(self.data.valid.reshape(-1))[:, 0]
        self.events = event_pixels(self.data, self.pair_ids)
        self.event_fraction = len(self.events) / (len(self.pair_ids) * len(self.pixels))
        self.theta = cfg.theta or self.data.theta
        # TrainConfig.dist_follows_level / event_follows_level: lowered for dark frames
        level = frame_level(self.data, train)
        self.w_dist = cfg.w_dist
        if cfg.dist_follows_level:
            self.w_dist *= level_factor(level, cfg.dist_full_level)
        self.w_event = cfg.w_event
        if cfg.event_follows_level and cfg.w_frame > 0:  # events only: no frames to balance
            self.w_event *= level_factor(level, cfg.event_full_level)
        needs = (  # a setting, the dataset field it reads (older files lack it), how to do without
            (cfg.event_polarity_offset > 0, "last_polarity", "with event_polarity_offset 0"),
            (cfg.event_threshold_sigma > 0, "event_total", "with event_threshold_sigma 0"),
            (cfg.event_anchor, "event_age_us", "without event_anchor"),
            (self.model.balance is not None, "event_total", "without event_polarity_balance"),
        )
        for on, field, without in needs:
            if on and getattr(self.data, field) is None:
                raise EvhdrError(
                    f"{dataset}: has no inter/{field} (sliced by an older evhdr); slice it "
                    f"again with `evhdr slice`, or train {without}."
                )
        if self.model.threshold is not None and not exposures_differ(self.data, train):
            all_frames = range(len(self.data.exposure_s))
            if exposures_differ(self.data, all_frames):  # the held-out frames took the others
                raise EvhdrError(
                    f"{dataset}: its frames alternate exposures, but with holdout_every "
                    f"{cfg.holdout_every} the training frames all have one, so they cannot tell "
                    "the contrast threshold; train with another holdout_every (3, or 0 to hold "
                    "out none)."
                )
            raise EvhdrError(
                f"{dataset}: every training frame has the same exposure, so the frames cannot "
                "tell the contrast threshold; train without event_threshold_learned (and slice "
                "with the sensor's threshold: `evhdr slice --theta`, a pipeline's slice.theta), "
                "or record at alternating exposures."
            )
        self.anchors = None  # TrainConfig.event_anchor: the training frames' poses
        if cfg.event_anchor:
            ids = sorted(train, key=lambda i: int(self.data.timestamps_us[i]))
            self.anchors = PoseSet(
                self.data.timestamps_us[ids].astype("int64"),
                self.data.c2w[ids].double().numpy(),
                source=str(dataset),
            )
        self.history: list[dict] = []
        self.last: dict[str, float] = {}  # the last good step's loss terms
        self.skipped, self._skips_in_a_row = 0, 0  # TrainConfig.nonfinite_skip

    # --- checkpoints -------------------------------------------------------------------
    def save(self) -> Path:
        self.out.mkdir(parents=True, exist_ok=True)
        state = {
            "model": self.model.state_dict(),
            "model_format": MODEL_FORMAT,
            "opt": self.opt.state_dict(),
            "step": self.step,
            "elapsed": self.elapsed,
            "grid": self.model.grid.occupied.cpu(),
            "use_grid": self.model.use_grid,
            "config": self.cfg.model_dump(),
            "dataset": self.dataset_path,
            "history": self.history,
            "w_dist": self.w_dist,
            "w_event": self.w_event,
            "skipped": self.skipped,
        }
        tmp = self.out / (CHECKPOINT + ".partial")
        torch.save(state, tmp)
        os.replace(tmp, self.out / CHECKPOINT)
        return self.out / CHECKPOINT

    def load(self, path: Path, state: dict | None = None) -> None:
        """Continue from the checkpoint at ``path`` (``state``: its contents, when already read)."""
        state = read_checkpoint(path, self.device) if state is None else state
        res = grid_resolution(self.cfg, max(state["step"] - 1, 0))  # as of the last step taken
        if self.cfg.field == "tensorf" and res != self.model.field.res:
            self.model.field.upsample(res)
            self.opt = make_optimizer(self.cfg, self.model)
        try:
            self.model.load_state_dict(state["model"])
        except RuntimeError as e:  # missing / unexpected / misshapen weights
            raise EvhdrError(
                f"{path}: its weights do not fit the model these training settings build "
                f"({_first_line(e)}); resume with the run's own settings "
                f"({self.out / 'config.yaml'}) or start a new run in another --out."
            ) from None
        self.opt.load_state_dict(state["opt"])
        self.step, self.elapsed = state["step"], state["elapsed"]
        self.model.grid.occupied = state["grid"].to(self.device)
        self.model.use_grid = state["use_grid"]
        self.history = state.get("history", [])
        self.skipped = state.get("skipped", 0)  # saved since session 73
        # the weights the run was trained with: a checkpoint from before dist_follows_level
        # (event_follows_level) has none, and was trained with the fixed weight
        self.w_dist = state.get("w_dist", self.cfg.w_dist)
        self.w_event = state.get("w_event", self.cfg.w_event)

    # --- one step ------------------------------------------------------------------------
    def train_step(self) -> dict[str, float]:
        """One optimiser step on one batch: L = w_e(step) L_e + w_frame L_c + w_unit L_u, plus
        the regularisers that are on. Returns (and keeps in ``last``) the step's loss terms."""
        cfg, m = self.cfg, self.model
        g = torch.Generator().manual_seed(cfg.seed * 1_000_003 + self.step)
        self._follow_schedule(g)
        b = sample_batch(
            self.data,
            self.pair_ids,
            self.pixels,
            self.events,
            cfg.batch_pixels,
            cfg.event_share,
            g,
            cfg.use_eexp,
            self.anchors,
        )
        dev = self.device
        o, d = b.o, b.d
        if b.o_e is not None:
            o, d = torch.cat([o, b.o_e]), torch.cat([d, b.d_e])
        out = m.render_rays(o.to(dev), d.to(dev), generator=g)
        n = cfg.batch_pixels
        lr = out["log_radiance"][: 2 * n]  # the frames' rays
        lr_e = lr if b.e_index is None else out["log_radiance"][b.e_index.to(dev)]  # L_e's
        l_e = event_loss(
            lr_e[:n],
            lr_e[n:],
            None if self.data.mono else b.channel.to(dev),  # mono: events see every channel
            event_counts(b, cfg.event_polarity_offset, m.balance).to(dev),
            self.theta,
            cfg.event_expected,
            self._event_sample_weights(b),
            m.reading,
            None if m.threshold is None else m.threshold.factor(),  # event_threshold_learned
        )
        x = m.log_exposure(lr, b.exposure_s.to(dev), b.eexp.to(dev))
        l_c = frame_loss(m.crf.observed(x), b.target.to(dev), cfg.frame_clip_level)
        l_u = unit_exposure_loss(m.crf)
        weight_e = event_weight(cfg, self.step, self.w_event)
        loss = self._with_regularisers(
            weight_e * l_e + cfg.w_frame * l_c + cfg.w_unit * l_u, x, out
        )
        self.opt.zero_grad(set_to_none=True)
        if not torch.isfinite(loss):
            return self._skip(f"loss became {float(loss.detach())}")
        loss.backward()
        grads = [p.grad for p in m.parameters() if p.grad is not None]
        if not torch.isfinite(torch.nn.utils.get_total_norm(grads)):
            return self._skip("the gradient became non-finite")
        self.opt.step()
        self.step += 1
        self._skips_in_a_row = 0
        self.last = {
            k: float(v.detach())
            for k, v in (("loss", loss), ("L_e", l_e), ("L_c", l_c), ("L_u", l_u))
        }
        return self.last

    def _skip(self, what: str) -> dict[str, float]:
        """A step whose loss or gradient is not finite changes no weight (TrainConfig.
        nonfinite_skip): it is counted and passed over, so the next step draws another batch;
        more than nonfinite_skip of them in a row raise FloatingPointError. Returns the last
        good step's terms, with "skipped" set."""
        self.step += 1
        self.skipped += 1
        self._skips_in_a_row += 1
        if self._skips_in_a_row > self.cfg.nonfinite_skip:
            row = self._skips_in_a_row
            raise FloatingPointError(
                f"{what} at step {self.step - 1}" + (f" ({row} steps in a row)" if row > 1 else "")
            )
        return {**self.last, "skipped": 1.0}

    def _follow_schedule(self, g: torch.Generator) -> None:
        """What the step number asks for before the batch: a fresh occupancy grid every
        occupancy_every steps from occupancy_start, the TensoRF grid's next resolution (a fresh
        optimiser: new parameter shapes), and the learning rate of this point of the run."""
        cfg, m = self.cfg, self.model
        if (
            cfg.occupancy_res
            and self.step >= cfg.occupancy_start
            and (self.step - cfg.occupancy_start) % cfg.occupancy_every == 0
        ):
            m.update_grid(g)
        res = grid_resolution(cfg, self.step)
        if cfg.field == "tensorf" and res != m.field.res:
            m.field.upsample(res)
            self.opt = make_optimizer(cfg, m)
        set_lr(self.opt, cfg, progress(cfg, self.step, self.elapsed))

    def _event_sample_weights(self, b: Batch) -> torch.Tensor | None:
        """L_e's per-sample weights, (n,) on the device, the product of those that are on (None:
        all 1): the unbiased draw's, the swing weight, the noise weight, and the whole weight
        where a frame is clipped when event_follows_level lowered it elsewhere."""
        cfg, dev, w_e = self.cfg, self.device, None
        if cfg.event_share_unbiased:
            w_e = draw_weights(b.counts, cfg.event_share, self.event_fraction).to(dev)
        if cfg.event_threshold_sigma > 0:
            w_s = swing_weights(b.counts, b.event_total, cfg.event_threshold_sigma, self.theta)
            w_e = w_s.to(dev) if w_e is None else w_e * w_s.to(dev)
        if cfg.event_noise_rate_hz > 0:
            w_n = noise_weights(b.window_s, cfg.event_noise_rate_hz).to(dev)
            w_e = w_n if w_e is None else w_e * w_n
        if self.w_event < cfg.w_event:
            whole = clipped_whole(b.target, b.channel, self.w_event / cfg.w_event).to(dev)
            w_e = whole if w_e is None else w_e * whole
        return w_e

    def _with_regularisers(self, loss: torch.Tensor, x: torch.Tensor, out: dict) -> torch.Tensor:
        """``loss`` plus each regulariser that is on, weighted: the CRF's shape prior over the
        log exposures ``x`` this batch's frames reach, the distortion loss of the rays ``out``,
        the field's total variation and L1."""
        cfg, m = self.cfg, self.model
        if cfg.w_crf_shape > 0:
            lo, hi = float(x.detach().min()), float(x.detach().max())
            loss = loss + cfg.w_crf_shape * crf_log_convexity(m.crf, lo, hi + 1e-3)
        if self.w_dist > 0:
            loss = loss + self.w_dist * distortion_loss(out["weights"], out["s"])
        if cfg.w_tv > 0 and hasattr(m.field, "tv_loss"):
            loss = loss + cfg.w_tv * m.field.tv_loss()
        if cfg.w_l1 > 0 and hasattr(m.field, "l1_loss"):
            loss = loss + cfg.w_l1 * m.field.l1_loss()
        return loss

    # --- the loop ------------------------------------------------------------------------
    def fit(self, progress: bool = True, callback=None) -> dict:
        cfg = self.cfg
        self.out.mkdir(parents=True, exist_ok=True)
        (self.out / "config.yaml").write_text(yaml.safe_dump(cfg.model_dump(), sort_keys=False))
        bar = _Progress(cfg.iters, self.step, enabled=progress)
        last: dict[str, float] = {}
        start_wall = time.monotonic() - self.elapsed
        first_loss = None
        if self.step == 0:
            self.save()  # a good state to fall back to from the very first step
        try:
            while self.step < cfg.iters:
                if cfg.minutes and (time.monotonic() - start_wall) > cfg.minutes * 60:
                    break
                try:
                    last = self.train_step()
                except FloatingPointError as exc:
                    raise EvhdrError(
                        f"training stopped: {exc}; the last good checkpoint is "
                        f"kept in {self.out / CHECKPOINT} (try a lower lr)."
                    ) from None
                first_loss = first_loss or last.get("loss")
                if "skipped" not in last and last["loss"] > 1e4 * max(first_loss, 1e-3):
                    raise EvhdrError(
                        f"training stopped: the loss exploded to {last['loss']:.3g}"
                        f" at step {self.step}; the last good checkpoint is kept in"
                        f" {self.out / CHECKPOINT} (try a lower lr)."
                    )
                self.elapsed = time.monotonic() - start_wall
                rays = 2 * cfg.batch_pixels
                bar.update(self.step, last, rays)
                if callback is not None:
                    t_cb = time.monotonic()
                    stop = callback(self)
                    start_wall += time.monotonic() - t_cb  # a callback's time is not training
                    if stop:
                        break  # the callback asked to stop
                if self.step % cfg.checkpoint_every == 0:
                    self.save()
        finally:
            bar.close()
        self.save()
        # w_dist, w_event: the weights this run trained with (the rules' choice, not the config's)
        summary = {"step": self.step, "elapsed_s": round(self.elapsed, 2)}
        summary.update(w_dist=self.w_dist, w_event=self.w_event)
        summary.update(self.last, skipped_steps=self.skipped)  # TrainConfig.nonfinite_skip
        summary.update(self.learned())
        (self.out / "train_summary.json").write_text(json.dumps(summary, indent=1))
        return summary

    def learned(self) -> dict[str, dict[str, float]]:
        """What the run learned of the sensor, by the setting that learns it (absent when off):
        "event_reading" (event_reading_learned), "polarity_balance" (event_polarity_balance),
        "threshold" (event_threshold_learned)."""
        m, out = self.model, {}
        if m.reading is not None:
            out["event_reading"] = m.reading.summary()
        if m.balance is not None:
            out["polarity_balance"] = m.balance.summary()
        if m.threshold is not None:
            out["threshold"] = m.threshold.summary(self.theta)
        return out


class _Progress:
    def __init__(self, total: int, done: int, enabled: bool) -> None:
        self.enabled = enabled
        self._t0, self._done0 = time.monotonic(), done
        if enabled:
            from rich.progress import BarColumn, Progress, TextColumn, TimeRemainingColumn

            self.p = Progress(
                TextColumn("train"),
                BarColumn(),
                TextColumn("{task.completed}/{task.total}"),
                TimeRemainingColumn(),
                TextColumn("{task.fields[info]}"),
                transient=False,
            )
            self.task = self.p.add_task("train", total=total, completed=done, info="")
            self.p.start()

    def update(self, step: int, losses: dict, rays_per_step: int) -> None:
        if not self.enabled:
            return
        dt = max(time.monotonic() - self._t0, 1e-6)
        rate = (step - self._done0) * rays_per_step / dt
        info = " ".join(f"{k}={v:.4f}" for k, v in losses.items()) + f" {rate:.0f} rays/s"
        self.p.update(self.task, completed=step, info=info)

    def close(self) -> None:
        if self.enabled:
            self.p.stop()


def train(
    dataset: str | Path,
    out: str | Path,
    cfg: TrainConfig,
    resume: bool = False,
    progress: bool = True,
    callback=None,
) -> Trainer:
    """Train (or resume) a run in ``out``; returns the trainer holding the model."""
    if note := cfg.schedule_warning():
        print(f"warning: {note}")
    ck = Path(out) / CHECKPOINT
    if resume:
        if not ck.exists():
            raise EvhdrError(f"{ck}: nothing to resume; start without --resume.")
        state = read_checkpoint(ck, pick_device(cfg.device))
        asked, cfg = cfg, as_trained(cfg, state["config"])
        if cfg.event_reading_learned != asked.event_reading_learned:
            print("note: this run was trained with the plain event count; it continues with it")
        t = Trainer(dataset, out, cfg)
        t.load(ck, state)
    elif ck.exists():
        raise EvhdrError(
            f"{out} already holds a run; pass --resume to continue it or choose another --out."
        )
    else:
        t = Trainer(dataset, out, cfg)
    t.fit(progress=progress, callback=callback)
    if t.skipped:  # TrainConfig.nonfinite_skip
        print(
            f"warning: {t.skipped} of {t.step} training steps were skipped, their loss or "
            "gradient not finite (train_summary.json: skipped_steps); if many, train with a "
            "lower lr"
        )
    return t


def as_trained(cfg: TrainConfig, saved: dict) -> TrainConfig:
    """``cfg`` for a run whose checkpoint holds the settings ``saved`` (resumed, or loaded with
    ``cfg`` built from ``saved``): a run saved before event_reading_learned existed (before
    session 47) read the counts plainly and has no reading's weights, so it is read so,
    whatever today's default; one saved before event_polarity_balance (session 65) read both
    polarities with one threshold, and is read so."""
    for key in ("event_reading_learned", "event_polarity_balance"):
        if key not in saved and getattr(cfg, key):
            cfg = cfg.model_copy(update={key: False})
    return cfg


def _first_line(e: Exception) -> str:
    lines = [ln.strip() for ln in str(e).splitlines() if ln.strip()]
    return " ".join(lines[:2])[:200]
