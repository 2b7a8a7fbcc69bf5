"""Training settings, validated on load (YAML or keyword arguments)."""

from __future__ import annotations

from pathlib import Path
from typing import Literal

import yaml
from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    ValidationError,
    ValidationInfo,
    field_validator,
    model_validator,
)

from capture.errors import EvhdrError, first_validation_error


class TrainConfig(BaseModel):
    model_config = ConfigDict(extra="forbid")

    field: Literal["tensorf", "mlp"] = Field(
        "tensorf", description="tensorf: fast factorised grid (default); mlp: the paper's MLP"
    )
    grid_res: int = Field(128, ge=16, le=512, description="tensorf final grid resolution per axis")
    grid_res_start: int = Field(
        32,
        ge=8,
        le=512,
        description="tensorf starting resolution: a coarse grid carries the events' level "
        "changes across large areas (a saturated wall) in few steps; measured on the default "
        "scene at 173x130, starting at 32 rather than 64 gave +1.5 dB at 750 steps",
    )
    upsample_at: list[int] = Field(
        [150, 300, 450, 600],
        description="steps at which the tensorf grid grows (geometrically) toward grid_res",
    )
    viewdirs: bool = Field(False, description="tensorf: feed the view direction to the MLP")
    n_samples: int = Field(96, ge=8, description="samples per ray")
    occupancy_res: int = Field(
        64, ge=0, description="empty-space grid resolution (at least 8); 0 = off"
    )
    occupancy_from: int | None = Field(
        None,
        ge=0,
        description="first step that skips empty space; None = when L_e is fully in (the end "
        "of event_warmup, and not before occupancy_every): in an over-exposed region only the "
        "events shape the geometry, and space pruned before they arrive gets no gradient to "
        "grow back (measured at 173x130, "
        "1250 steps: pruning from step 300 instead cost 1.2 dB on desk and 2.8 dB on studio)",
    )
    occupancy_every: int = Field(200, ge=1, description="steps between grid updates")
    batch_pixels: int = Field(512, ge=1, description="event samples per step (2 rays each)")
    event_share: float = Field(
        0.5,
        ge=0,
        le=1,
        description="share of each step's samples drawn where the pair has events, the rest "
        "uniform over pixels (zero counts included): drawn uniformly, the edges of the quarter of "
        "the pixels that see events between two frames were under-fitted (EventNeRF prefers event "
        "pixels too). Against 0 at the quick size: +0.6 dB mean over 16 runs, CRF error 0.057 -> "
        "0.039; on the held-out gallery -0.12 dB (docs/settings.md)",
    )
    event_share_unbiased: bool = Field(
        False,
        description="weigh each L_e sample by the inverse of how much event_share raised its "
        "chance to be drawn (train.draw_weights), so that L_e is a uniform draw's mean: the "
        "preference then places edges without tilting the fit towards larger changes. Off: +0.56 "
        "dB mean at the quick size (session 29) but -1.21 dB on the default pipeline; with the "
        "learned reading (session 79), which it lets move, +0.16 to +0.31 dB on three suite "
        "recordings at 3000 steps and -0.33 on the default pipeline (docs/settings.md)",
    )
    iters: int = Field(2000, ge=1, description="optimisation steps")
    minutes: float | None = Field(
        None,
        gt=0,
        description="wall-time budget in minutes; stops when spent, and the lr decays over "
        "whichever of iters and minutes runs out first, the minutes counted from their first 5% "
        "on (train.TIME_GRACE: start-up time sets no lr), so a run that ends on its iters with "
        "that to spare repeats bit for bit, and one the clock ends or paces does not",
    )
    lr: float | None = Field(
        None,
        gt=0,
        description="initial lr of networks and CRF; None = the field's default: "
        "mlp 5e-4 (the paper's), tensorf 5e-3 (its tiny MLP needs more for a short run)",
    )
    lr_final: float | None = Field(
        None, gt=0, description="lr at the last step (exponential decay); None = lr / 10"
    )
    grid_lr: float = Field(
        0.02, gt=0, description="tensorf grid parameters' initial lr (decays like lr; TensoRF)"
    )
    theta: float | None = Field(None, gt=0, description="contrast threshold; None = dataset's")
    w_event: float = Field(1.0, ge=0, description="weight of L_e")
    event_expected: bool = Field(
        False,
        description="L_e compares theta x count with the mean count a change would give "
        "(losses.expected_event_change: a pixel's reference level at an unknown offset within "
        "+-theta) instead of with the change itself, which the plain count reads short below a "
        "threshold and half a threshold short above. Off: it gains under strong camera shake "
        "(studio blur, 346x260, 10000 steps: 33.00 dB against 30.74) and loses over-exposed "
        "(desk, 3000 steps: 31.90 -> 30.76); event_reading_learned learns this reading instead "
        "(docs/settings.md)",
    )
    event_reading_learned: bool = Field(
        True,
        description="L_e compares theta x count with a learned reading of the rendered change "
        "(losses.EventReading: g(d) = d - a tanh(d / b), its two numbers trained with the field "
        "and reported in train_summary.json's event_reading) instead of the change itself: how "
        "much shorter than a change its count reads depends on the recording's motion. The "
        "default since session 50: at 346x260 and 3000 steps, plain -> this, desk blur 30.20 -> "
        "32.82 dB, desk over-exposed 31.90 -> 32.21, held-out gallery over-exposed 25.19 -> "
        "25.08; at the quick size 0.22 dB behind on the mean (docs/settings.md). Off: the paper's "
        "plain count. Choosing event_expected, event_anchor or an event_polarity_offset turns it "
        "off",
    )
    event_reading_start_slope: float = Field(
        0.95,
        gt=0,
        lt=1,
        description="event_reading_learned: the small-change slope its reading starts at (a "
        "/ theta starts at 0.5); near 1 the plain count, 0.5 event_expected's formula "
        "(sessions 47-49's start, which lost 5.4 dB on desk blur at 96x72 and 400 steps "
        "where this start loses 0.3; at 346x260 and 3000 steps 33.05 against 32.82)",
    )
    event_polarity_balance: bool = Field(
        True,
        description="learn the ratio of the sensor's OFF contrast threshold to its ON one "
        "(losses.PolarityBalance, their mean held at theta; reported in train_summary.json's "
        "polarity_balance) and read a pair's events as theta (2 n_on - 2 r n_off) / (1 + r) "
        "instead of theta (n_on - n_off): a DAVIS's biases set the two apart, and with one "
        "threshold read for both a pixel swung up and back ends with a net count. Needs the "
        "dataset's inter/event_total. Off -> on at the pipeline's size, a recording whose OFF "
        "thresholds are 1.5x its ON ones: 25.32 -> 31.19 dB, CRF RMS 0.046 -> 0.021 (r learned "
        "1.62); equal thresholds, seeds 0 and 1: 31.63 -> 31.61, 31.80 -> 31.97 (docs/settings.md)",
    )
    event_threshold_learned: bool = Field(
        False,
        description="learn the sensor's mean contrast threshold as a multiple of theta "
        "(losses.ThresholdScale, within [1/3, 3]; train_summary.json's threshold). Needs "
        "training frames at two exposures (capture or simulator alternate_exposure): with one, "
        "the threshold's scale is not observable and theta sets the field's log contrast. "
        "Exposures 4x apart, the default recording: a 0.45 sensor sliced at 0.3 gave 31.75 dB "
        "(threshold read 0.416) against 25.91 fixed; at the right threshold it cost 0.83 dB "
        "(31.88 against 32.71), at exposures 2x apart 3.16 (docs/benchmarks.md, 'A learned "
        "threshold'). Off: it costs where the given threshold is right",
    )
    event_anchor: bool = Field(
        False,
        description="render L_e's two rays not at the pair's exposure starts but at each pixel's "
        "last event before each of them (the dataset's inter/event_age_us; poses interpolated "
        "between the training frames, where the anchor lies after the first one): there the "
        "pixel's log radiance sat on its reference level, so theta x count is the change between "
        "the anchors exactly. A pair whose pixel fired last before both frames then says nothing. "
        "Up to 2x the rays per step. Off: desk at 346x260, at equal steps under-exposed +0.35 dB "
        "but SSIM and LPIPS worse; in equal time over-exposed -4.19 dB (docs/settings.md)",
    )
    event_polarity_offset: float = Field(
        0.0,
        ge=0,
        le=0.5,
        description="kappa: L_e compares the rendered log change of a pair (i, j) with theta x "
        "(count + kappa x (p_j - p_i)) instead of theta x count, p the polarity of the pixel's "
        "last event before each frame (the dataset's inter/last_polarity; 0 where none): after a "
        "rise a pixel's level sits more often above its reference, so the plain count reads the "
        "larger changes short. 0: 0.25 brought L_e's target nearer the truth but the field better "
        "on some recordings only (the quick suite -0.35 dB mean, worse in 9 of 12; "
        "docs/settings.md)",
    )
    event_threshold_sigma: float = Field(
        0.03,
        ge=0,
        le=0.3,
        description="the spread of the pixels' contrast thresholds (log units, one std per pixel "
        "and polarity; v2e's and this simulator's 0.03): L_e weighs a (pair, pixel) sample by 1 / "
        "(1 + 2 sigma^2 n_on n_off / theta^2), normalised to a mean of 1 over the batch, n_on and "
        "n_off its ON and OFF events (the dataset's inter/event_total and inter/counts): the "
        "inverse of the variance the thresholds' mismatch adds to the net count of a pixel swung "
        "up and down, beside one threshold's worth in every sample. A pixel whose events all go "
        "one way keeps weight 1. 0 -> 0.03 at the pipeline's size: +0.32 to +1.45 dB on five "
        "recordings (docs/settings.md). Set it to a sensor's own spread where that is known; 0 "
        "weighs every sample alike",
    )
    event_noise_rate_hz: float = Field(
        0.0,
        ge=0,
        description="the sensor's background-activity rate per pixel (Hz, events of both "
        "polarities; `evhdr info` reads it where the frames show the scene still, its 'sensor "
        "noise' line, an upper bound: 0.17 for the simulator's 0.1): L_e weighs a (pair, "
        "pixel) sample by 1 / (1 + 6 rate dt), dt its pair's frame interval, normalised to a "
        "mean of 1 over the batch (train.noise_weights): each noise event adds a random +-1 to "
        "a pair's net count, so a long window's count is the less certain. 0 weighs every "
        "window alike. The default recording with 5 Hz of "
        "noise: 28.41 -> 29.63 dB, 2.5 Hz: 30.27 -> 30.83, 1 Hz: 31.51 -> 31.40 (0.1 Hz: 31.59); "
        "studio at 5 Hz 26.21 -> 25.69 (SSIM and LPIPS better), so off: compare both on a noisy "
        "sensor (docs/benchmarks.md, 'A sensor with background activity or hot pixels')",
    )
    event_warmup: tuple[int, int] = Field(
        (300, 600),
        description="L_e's weight ramps from 0 at the first step to w_event at the second: the "
        "frames build geometry first (the paper uses L_e from the start; measured here it slows a "
        "short run down)",
    )
    w_frame: float = Field(1.0, ge=0, description="weight of L_c (paper lambda_c)")
    frame_clip_level: float | None = Field(
        None,
        gt=0,
        le=1,
        description="LDR level (0-1) at or above which a recorded frame value counts as clipped: "
        "it then says only that the pixel reached the level, and L_c charges a prediction there "
        "only for falling short of it. None (the default, the paper's): plain MSE everywhere, so "
        "a saturated pixel keeps pushing its radiance up a little, as G approaches 1 only "
        "asymptotically. 0.98 gained over-exposed at 173x130 but lost 1.55 dB on over-exposed "
        "desk at 346x260, where the events under-count a lamp's step (docs/settings.md)",
    )
    frame_read_noise: bool = Field(
        False,
        description="model the frames' read noise: G spans exactly 0 (zero exposure) to 1, and "
        "L_c compares a frame with the mean value the sensor records when Gaussian noise of a "
        "learned std (per channel, in exposure units) is added to the exposure before G clips it "
        "at zero (crf.CRF.observed), so that a dark frame's noise floor is not taken for a toe in "
        "G that lifts the shadows. Renders, the exported CRF and the evaluation use the "
        "noise-free G. 3% more time per step. Off: small gains on some under-exposed recordings, "
        "-2.02 dB on over-exposed desk (docs/settings.md)",
    )
    w_unit: float = Field(0.5, ge=0, description="weight of L_u (paper lambda_u)")
    w_dist: float = Field(
        1e-3,
        ge=0,
        description="weight of Mip-NeRF 360's distortion loss at frames of mean level "
        "dist_full_level or brighter (see dist_follows_level; compact weights along each ray: "
        "no fog, no floaters). Where the frames are saturated only the events shape the "
        "geometry, and without it the field put the bright wall in front of where it is. "
        "Measured at 173x130, 1500 steps, two seeds (pairs 1,2,4,8,16): desk 23.1 / 23.4 -> "
        "26.8 / 25.4 dB, studio 28.9 / 26.7 -> 28.0 / 27.1 dB; 3e-3 was worse on both, 1e-2 "
        "broke the run",
    )
    dist_follows_level: bool = Field(
        True,
        description="lower w_dist for dark frames: scale it by min(1, level / dist_full_level)^2, "
        "level = mean LDR of the training frames. L_c's pull on the geometry grows with the "
        "square of the frames' level (the CRF's slope follows it), so at a fixed weight the "
        "distortion loss outweighs a dark recording's frames. It never raises the weight, and "
        "leaves it whole at the level it was measured at: there, in saturated regions, it is the "
        "geometry's only prior beside the events. Its first, uncapped form: +3.67 dB "
        "under-exposed at the quick size, -2.7 dB over-exposed at 173x130, hence the cap "
        "(docs/settings.md)",
    )
    dist_full_level: float = Field(
        0.45,
        gt=0,
        le=1,
        description="mean training-frame level (LDR, 0-1) at and above which w_dist applies "
        "whole: about the level of the over-exposed recordings w_dist was measured on (desk at "
        "173x130: 0.452; the suite's over-exposed recordings: 0.46-0.57)",
    )
    event_follows_level: bool = Field(
        True,
        description="lower w_event for dark frames as dist_follows_level lowers w_dist: scale it "
        "by min(1, level / event_full_level)^2, level = mean LDR of the training frames, except "
        "on samples whose frame is clipped (SATURATED or more on the pixel's channel, "
        "train.clipped_whole), which keep the whole weight. L_c's pull on the log radiance grows "
        "with the square of the frames' level and L_e's does not, so at a fixed weight the "
        "events, which read a change short, outweigh a dark recording's frames: its log contrast "
        "came out compressed and its CRF too steep. Where a frame is clipped L_c has nothing to "
        "balance. Off -> on at the pipeline's size: the under-exposed profile 25.05 -> 27.85 dB, "
        "the quarter-exposure profile 28.83 -> 30.42 (docs/settings.md). Frames at "
        "event_full_level or brighter train as without it; events only (w_frame 0) keep the whole "
        "weight",
    )
    event_full_level: float = Field(
        0.45,
        gt=0,
        le=1,
        description="mean training-frame level (LDR, 0-1) at and above which w_event applies "
        "whole with event_follows_level: the level it was set at on the over-exposed "
        "recordings (as dist_full_level)",
    )
    w_tv: float = Field(0.0, ge=0, description="tensorf density total variation weight")
    w_l1: float = Field(1e-4, ge=0, description="tensorf L1 on density features (kills fog)")
    w_crf_shape: float = Field(
        1.0,
        ge=0,
        description="weight of a prior on the CRF's shape: ln G concave in log exposure over the "
        "log exposures each batch's frames reach (crf.log_convexity; true of gamma curves, a "
        "linear sensor, film-like S-curves and sigmoids, not of a multi-slope knee sensor: set 0 "
        "for one). One exposure cannot tell a field whose bright log range is squeezed from a "
        "true one (G o h^-1 fits the frames as well, for any increasing h), and the events read "
        "the larger changes short: an under-exposed recording learned a G far too steep in its "
        "upper half. 0 -> 1 at the pipeline's size: desk under-exposed 27.81 -> 28.10 dB, CRF RMS "
        "0.035 -> 0.018 (docs/settings.md)",
    )
    crf_model: Literal["learned", "linear"] = Field(
        "learned",
        description="the response G: 'learned', a monotone MLP per channel (the paper's); "
        "'linear', a sensor whose frames are its raw linear read-out, black level removed, "
        "clipped at white, only a gain per channel learned (crf.LinearCRF): its shape known, "
        "the frames hold the field's log contrast too. Learned -> linear on a linear sensor's "
        "desk over-exposed (346x260, 2000 steps): the suite's recording 28.96 -> 30.86 dB, the "
        "pipeline's linear profile 30.60 -> 30.57; on gamma-2.2 frames 31.91 -> 20.99. Learned "
        "by default; linear for frames known to be linear (docs/benchmarks.md, 'A sensor with a "
        "linear response')",
    )
    crf_monotone: bool = Field(True, description="monotone CRF parameterisation")
    crf_hidden: int = Field(32, ge=2, description="hidden units per CRF channel")
    use_eexp: bool = Field(True, description="model intra-exposure blur with E_exp (Eq. 7)")
    holdout_every: int = Field(
        0, ge=0, description="hold out every k-th frame for novel-view tests (0 = none)"
    )
    checkpoint_every: int = Field(500, ge=1, description="steps between checkpoints")
    nonfinite_skip: int = Field(
        10,
        ge=0,
        description="steps in a row whose loss or gradient is not finite that are skipped (no "
        "update; the next step draws a new batch) before training stops with the last good "
        "checkpoint kept; 0 stops at the first. The run's summary counts the skipped steps",
    )
    seed: int = Field(0, description="random seed")
    device: Literal["auto", "cpu", "cuda"] = Field("auto", description="auto = CUDA if present")
    threads: int | None = Field(None, ge=1, description="CPU threads for torch; None = default")

    @field_validator("occupancy_res")
    @classmethod
    def _occupancy(cls, v: int) -> int:
        if 0 < v < 8:
            raise ValueError("use 0 (off) or a resolution of at least 8")
        return v

    @field_validator("event_share_unbiased")
    @classmethod
    def _unbiased(cls, v: bool, info: ValidationInfo) -> bool:
        if v and info.data.get("event_share", 0.0) >= 1:
            raise ValueError(
                "needs event_share below 1 (a draw of event pixels only has no zero-count "
                "samples to weigh)"
            )
        return v

    @model_validator(mode="before")
    @classmethod
    def _other_reading(cls, data):
        """The learned reading is the default; a setting that asks for another reading of the
        count (event_expected, event_anchor, event_polarity_offset) turns it off, unless it is
        named too (then ``_reading`` and ``_polarity`` refuse what cannot go together)."""
        if isinstance(data, dict) and "event_reading_learned" not in data:
            try:
                offset = float(data.get("event_polarity_offset") or 0)
            except (TypeError, ValueError):
                offset = 0.0  # not a number: the field's own check names it
            if data.get("event_expected") or data.get("event_anchor") or offset > 0:
                data = {**data, "event_reading_learned": False}
        return data

    @field_validator("event_reading_learned")
    @classmethod
    def _reading(cls, v: bool, info: ValidationInfo) -> bool:
        if v and info.data.get("event_expected"):
            raise ValueError("learns the reading that event_expected fixes, so use one of the two")
        return v

    @field_validator("crf_model")
    @classmethod
    def _crf_model(cls, v: str, info: ValidationInfo) -> str:
        if v == "linear" and info.data.get("frame_read_noise"):
            raise ValueError("has no read-noise model; train it with frame_read_noise false")
        return v

    @field_validator("event_polarity_offset")
    @classmethod
    def _polarity(cls, v: float, info: ValidationInfo) -> float:
        slack = ("event_anchor", "event_expected", "event_reading_learned")
        if v > 0 and any(info.data.get(k) for k in slack):
            raise ValueError(
                "corrects the plain count; event_anchor (which reads the count where it is "
                "exact), event_expected and event_reading_learned (which model the slack as "
                "unknown) take its place, so use one of them"
            )
        return v

    @property
    def occupancy_start(self) -> int:
        """First step that skips empty space: occupancy_from, or the end of event_warmup but
        not before one occupancy period (an untrained field is near empty everywhere: with L_e
        from step 0, a grid taken at step 0 left the events-only run at 173x130 rendering zero
        radiance where the emitter is)."""
        if self.occupancy_from is not None:
            return self.occupancy_from
        return max(self.event_warmup[1], self.occupancy_every)

    def schedule_warning(self) -> str | None:
        """One sentence naming what a run of ``iters`` steps never reaches of the step schedule
        (event_warmup, upsample_at, the occupancy grid), or None. The schedule is in steps and
        sized for the default 2000; a shorter run that keeps it trains in its warm-up throughout
        (the quick profile, 600 steps, 173x130: 20.94 dB with it, 24.00 with it scaled to the
        run, session 29)."""
        late = []
        if self.w_event > 0 and self.event_warmup[1] >= self.iters:
            late.append(f"L_e reaches its full weight at step {self.event_warmup[1]}")
        if self.field == "tensorf" and self.upsample_at and max(self.upsample_at) >= self.iters:
            late.append(f"the grid grows until step {max(self.upsample_at)}")
        if self.occupancy_res and self.occupancy_start >= self.iters:
            late.append(f"empty space is skipped from step {self.occupancy_start}")
        if not late:
            return None
        return (
            f"the training schedule outlasts the run's {self.iters} steps ({', '.join(late)}): "
            "scale event_warmup, upsample_at and occupancy_every to the run, as the quick "
            "profile in pipeline.yaml does."
        )

    @property
    def lr_start(self) -> float:
        return self.lr if self.lr is not None else (5e-4 if self.field == "mlp" else 5e-3)

    @property
    def lr_end(self) -> float:
        return self.lr_final if self.lr_final is not None else self.lr_start / 10

    def train_frames(self, n: int) -> list[int]:
        if self.holdout_every <= 1:
            return list(range(n))
        return [i for i in range(n) if i % self.holdout_every != self.holdout_every - 1]


def load_train_config(path: str | Path | None, **overrides) -> TrainConfig:
    data: dict = {}
    if path is not None:
        path = Path(path)
        if not path.exists():
            raise EvhdrError(f"{path}: no such training config.")
        data = yaml.safe_load(path.read_text()) or {}
        if not isinstance(data, dict):
            raise EvhdrError(f"{path}: a training config is a mapping of settings.")
    data.update({k: v for k, v in overrides.items() if v is not None})
    try:
        return TrainConfig(**data)
    except ValidationError as exc:
        raise EvhdrError(f"training setting {first_validation_error(exc, TrainConfig)}.") from None
