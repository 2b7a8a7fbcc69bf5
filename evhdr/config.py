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
        "uniform over pixels (zero counts included): a quarter of the pixels see events between "
        "two frames, and drawn uniformly their edges were under-fitted (the field's log change "
        "against theta x count had slope 0.4-0.7 on pairs 2-16 frames apart). EventNeRF samples "
        "event pixels preferentially too. Measured at 96x72, 1 minute (bench/suite.py's quick "
        "schedule), novel-view HDR PSNR over 16 runs (2 scenes x over-/under-exposed/blur, "
        "seeds 0-1, studio 0-3): mean +0.6 dB against 0 (10 of 16 better; studio over-exposed "
        "+1.9, desk under-exposed -0.6), CRF error 0.057 -> 0.039, log-contrast slope "
        "0.84 -> 0.93; a share of 0.25 was a coin flip (8 runs). On the held-out scene (gallery, "
        "6 runs, the same protocol) it did not carry over: -0.12 dB against 0, CRF error "
        "0.039 against 0.032",
    )
    event_share_unbiased: bool = Field(
        False,
        description="weigh each L_e sample by the inverse of how much event_share raised its "
        "chance to be drawn (train.draw_weights), so the loss is a uniform draw's mean: the "
        "preference then places edges without tilting the fit towards larger changes. With "
        "event_expected and frame_clip_level 0.98, desk, seed 0, novel-view HDR PSNR against "
        "the defaults: over-exposed 27.77 -> 28.29 (173x130, 1200 steps), 31.20 -> 31.49 "
        "(346x260, 1900 steps), studio 23.11 -> 25.39 (173x130); under-exposed 27.36 -> "
        "27.18 and 24.75 -> 26.22. The suite's --set rows (docs/benchmarks.md): 346x260 desk, "
        "4 min, over-exposed -0.26, blur +1.65, under-exposed +1.23 dB; quick, 400 steps "
        "each (session 28), desk+studio -0.39 / -0.95 / +0.74, gallery +0.51 / -0.26 / "
        "+0.62. Alone (session 29, quick, 400 steps, 24 runs): +0.56 dB mean, ahead in 16 "
        "(over-exposed +1.22, blur -0.35, under-exposed +0.32 on desk+studio, gallery "
        "+1.08); but on the default pipeline (346x260, 2000 steps) 30.69 -> 29.48. No "
        "default: it carries the candidate's under-exposed gain (event_expected alone lost "
        "there), and loses on blur and at the pipeline's size",
    )
    iters: int = Field(2000, ge=1, description="optimisation steps")
    minutes: float | None = Field(
        None,
        gt=0,
        description="wall-time budget in minutes; stops when spent, and the lr decays over "
        "whichever of iters and minutes runs out first (a timed run is then not bit-for-bit "
        "repeatable)",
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
        "+-theta) instead of with the change itself. The plain loss reads a change below one "
        "threshold as about half of itself and a larger one as half a threshold short, which "
        "compresses a dark recording's log contrast. Measured, novel-view HDR PSNR, desk, seed "
        "0, off -> on: under-exposed 27.36 -> 28.18 (173x130, 1200 steps) and 24.75 -> 26.46 "
        "(346x260, 1900 steps), blur 29.00 -> 30.35 (173x130); but under-exposed studio 27.77 "
        "-> 27.66 and over-exposed desk 27.77 -> 25.29 (173x130): its saturated regions, "
        "which only the events place, came out brighter still; so it is no default. Session 46, "
        "346x260, 3000 steps, off -> on: blur desk 30.20 -> 33.40, studio 30.47 -> 32.15 (the "
        "CRF within 0.02 on both), over-exposed desk 31.90 -> 30.76 (docs/benchmarks.md, 'The "
        "counts' bias or their scatter?'); session 47, studio blur at 10000 steps: 33.00 (the "
        "default 30.74): for a recording under strong camera shake",
    )
    event_reading_learned: bool = Field(
        True,
        description="L_e compares theta x count with a learned reading of the rendered change "
        "(losses.EventReading: g(d) = d - a tanh(d / b), its two numbers trained with the "
        "field) instead of the change itself: how much shorter than a change its count reads "
        "depends on the recording's motion (against the simulator's truth, a change of 0.1-0.25 "
        "thresholds reads 0.2 x itself in smooth motion, 0.55 x under camera shake; one of 3-5 "
        "thresholds 0.32 of a threshold short on both). The learned numbers are in "
        "train_summary.json's event_reading. The default since session 50, started near the "
        "plain count (event_reading_start_slope): at 346x260 and 3000 steps, novel-view HDR "
        "PSNR, plain -> this, desk blur 30.20 -> 32.82, desk over-exposed 31.90 -> 32.21, "
        "held-out gallery over-exposed 25.19 -> 25.08; at "
        "96x72 and 400 steps 0.2-0.5 dB behind on most recordings (docs/benchmarks.md, 'A "
        "learned reading of the counts'). Off: the paper's plain count. Choosing "
        "event_expected, event_anchor or an event_polarity_offset turns it off",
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
    event_anchor: bool = Field(
        False,
        description="render L_e's two rays not at the pair's exposure starts but at each "
        "pixel's last event before each of them (the dataset's inter/event_age_us; poses "
        "interpolated between the training frames, where the anchor lies after the first "
        "one): there the pixel's log radiance sat on its reference level, so theta x count is "
        "the change between the anchors exactly, where between the exposure starts a change "
        "below a threshold mostly reads as none. A pair whose pixel fired last before both "
        "frames then says nothing. Up to 2x the rays per step (1.7-1.9x the time measured). "
        "Measured, desk under-exposed, 346x260, seed 0, novel views, off -> on: 12 minutes "
        "(4568 -> 3108 steps) HDR PSNR 25.03 -> 25.17, LDR 20.12 -> 21.90, CRF error "
        "0.196 -> 0.151, but SSIM 0.894 -> 0.868 and LPIPS 0.141 -> 0.195; at 3108 steps "
        "both, 24.82 -> 25.17 and SSIM 0.885 -> 0.868, LPIPS 0.160 -> 0.195 (reading the "
        "pairs without events at the exposure starts instead kept that loss: 0.872, 0.194); "
        "over-exposed, 12 minutes, 31.16 -> 26.97 (2687 -> 1449 steps). So it is no default",
    )
    event_polarity_offset: float = Field(
        0.0,
        ge=0,
        le=0.5,
        description="kappa: L_e compares the rendered log change of a pair (i, j) with theta x "
        "(count + kappa x (p_j - p_i)) instead of theta x count, p the polarity of the pixel's "
        "last event before each frame (the dataset's inter/last_polarity; 0 where none). "
        "Between its events a pixel's level sits up to a threshold either side of its "
        "reference, and after a rise more often above it, so the plain count reads the larger "
        "changes short. Against the simulator's truth (bench/event_reading.py, 173x130, the "
        "training draw), the slope of L_e's target on the true change, plain -> 0.25 -> 0.5: "
        "desk 0.917 -> 0.967 -> 1.018, studio 0.940 -> 0.976 -> 1.012, gallery 0.961 -> "
        "0.995 -> 1.030. But the better target gave a better field on some recordings only. "
        "Measured, 346x260, COLMAP poses, 2000 steps, novel views, the same dataset, 0 -> "
        "0.25, HDR PSNR: the default recording 30.72 -> 31.14, desk under-exposed 28.10 -> "
        "28.43, desk blur 29.84 -> 31.02, held-out gallery blur 26.20 -> 26.44 (its CRF "
        "worse), but studio 28.09 -> 27.88 and held-out gallery under-exposed 26.92 -> "
        "26.91; the quick suite (96x72, 400 steps) -0.35 dB mean, worse in 9 of 12 runs "
        "(docs/benchmarks.md, session 36). So it is no default; it may help a blurred recording",
    )
    event_threshold_sigma: float = Field(
        0.03,
        ge=0,
        le=0.3,
        description="the spread of the pixels' contrast thresholds (log units, one std per pixel "
        "and polarity; v2e's and this simulator's 0.03): L_e weighs a (pair, pixel) sample by 1 / "
        "(1 + 2 sigma^2 n_on n_off / theta^2), normalised to a mean of 1 over the batch, n_on and "
        "n_off its ON and OFF events (the dataset's inter/event_total and inter/counts). A pixel "
        "swung up and down between two frames gathers a net count that drifts from its net change "
        "by sigma x (n_on - n_off) in the thresholds' mismatch; beyond what a change of the same "
        "net count would carry, that adds a variance 2 sigma^2 n_on n_off beside about one "
        "threshold's worth (theta^2) in every sample, so this is the inverse-variance weight. A "
        "pixel whose events all go one way keeps weight 1. Measured, 346x260, COLMAP poses, 2000 "
        "steps, novel views, the same dataset, 0 -> 0.03, HDR PSNR: the default recording 30.67 "
        "-> 31.15, desk under-exposed 28.07 -> 28.39, studio 28.22 -> 28.58, desk blur 29.92 -> "
        "30.85, held-out gallery blur 26.24 -> 27.69; SSIM, LPIPS and LDR better or level in all "
        "five (docs/benchmarks.md, session 40). Set it to a sensor's own spread where that is "
        "known; 0 weighs every sample alike",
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
        "it then says only that the pixel reached the level, and L_c charges a prediction "
        "there only for falling short of it. None (default, the paper's): plain MSE "
        "everywhere, so a saturated pixel keeps pushing its radiance up a little, as G "
        "approaches 1 only asymptotically. Measured, novel-view HDR PSNR, seed 0, None -> "
        "0.98: at 173x130, 1200 steps, over-exposed desk 27.77 -> 29.13, studio 23.13 -> "
        "25.15, gallery 25.31 -> 25.63, under-exposed desk 27.32 -> 27.33, blur desk 29.01 -> "
        "28.90; but at 346x260, 1900 steps, over-exposed desk 31.18 -> 29.63 (the saturated "
        "regions fell short: the events under-count a lamp's step), so it is no default",
    )
    frame_read_noise: bool = Field(
        False,
        description="model the frames' read noise: G spans exactly 0 (zero exposure) to 1, "
        "and L_c compares a frame with the mean value the sensor records when Gaussian noise of "
        "a learned std (per channel, in exposure units) is added to the exposure before G "
        "clips it at zero (crf.CRF.observed). A dark frame's noise floor is then explained by "
        "the noise, not by a toe in G that lifts the shadows' radiance; renders, the exported "
        "CRF and the evaluation use the noise-free G. 3% more time per step. Measured, "
        "novel-view HDR PSNR, 173x130, 800 steps, off -> on: under-exposed desk 27.40 -> "
        "27.96 and 27.16 -> 27.33 (seeds 0, 1), gallery 28.02 -> 27.68 and 26.78 -> 27.02, "
        "over-exposed gallery 24.11 -> 24.28 but desk 25.64 -> 23.62; at 346x260, 3108 steps, "
        "desk under-exposed 24.82 -> 25.03 with the shadows as bright as before "
        "(docs/benchmarks.md, session 25); so it is no default",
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
        "square of the frames' level (the CRF's slope follows the level), so at a fixed weight "
        "the distortion loss outweighs the frames of a dark recording. It never raises the "
        "weight, and leaves it whole at the level it was measured at: there, in saturated "
        "regions, it is the geometry's only prior beside the events. Its first form, "
        "(level / 0.5)^2 with no cap (0.8 of this one's weight on dark frames), measured "
        "against the fixed weight under-exposed (frames' level 0.18-0.24): suite protocol "
        "(quick size, desk / studio / held-out gallery, seeds 0 and 1, paired) +3.67 dB, ahead "
        "in 6 of 6; 173x130, 2700 steps, desk, seed 0: +1.4 dB. But it also lowered the weight "
        "of over-exposed frames (desk 173x130, level 0.452: 0.82 of it) and lost 2.7 / 2.5 dB "
        "there at 2700 steps (seeds 0 / 1), hence the cap",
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
        description="lower w_event for dark frames as dist_follows_level lowers w_dist: scale "
        "it by min(1, level / event_full_level)^2, level = mean LDR of the training frames, "
        "except on samples whose frame is clipped (SATURATED or more on the pixel's channel, "
        "train.clipped_whole), which keep the whole weight. L_c's pull on the field's log "
        "radiance grows with the square of the frames' level (the CRF's slope follows it) and "
        "L_e's does not, so at a fixed weight the events, which read a change about theta / 3 "
        "short (docs/benchmarks.md, session 32), outweigh a dark recording's frames: its log "
        "contrast came out compressed and its CRF too steep, and two exposures of one scene "
        "gave different reconstructions. Where a frame is clipped L_c has nothing to balance, "
        "and without the exception a saturated lamp, its events weakened, came out 4.6x too "
        "bright (LPIPS 0.209 -> 0.290). Measured, novel-view HDR PSNR / SSIM / LPIPS / CRF "
        "RMS (CRF over session 33's range, clipped pixels included), 346x260, COLMAP poses, "
        "2000 steps, off -> on: under-exposed profile 25.05 / "
        "0.860 / 0.209 / 0.139 -> 27.85 / 0.882 / 0.192 / 0.082; quarter-exposure 28.83 -> "
        "30.42 / 0.914 / 0.143 / 0.038, which brings it within 0.35 dB of the default (1.94 "
        "before); the quick suite, desk + studio under-exposed, seeds 0-1: +0.48 dB mean, "
        "ahead in 4 of 4, held-out gallery under-exposed (346x260) 23.23 -> 26.56 (CRF "
        "0.088 -> 0.045), at the quick size +0.16 / -1.20 (seeds 0 / 1); "
        "frames at event_full_level or brighter (the default recording, level 0.455, and the "
        "suite's over-exposed ones) train exactly as before. Events only (w_frame 0) keep "
        "the whole weight",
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
        description="weight of a prior on the CRF's shape: ln G concave in log exposure over "
        "the log exposures each batch's frames reach (crf.log_convexity; true of gamma curves, "
        "a linear sensor, film-like S-curves and sigmoids, not of a multi-slope knee sensor: "
        "set 0 for one). One exposure cannot tell a field whose bright log range is squeezed "
        "from a true one (G o h^-1 fits the frames as well, for any increasing h); only the "
        "events can, and they read the larger changes short. An under-exposed recording, whose "
        "frames barely reach the response's upper half, then learned a G that rose there far "
        "too steeply, which its LDR views at longer exposures showed. Measured with "
        "event_follows_level, 346x260, COLMAP poses, 2000 steps, novel views, 0 -> 1, HDR "
        "PSNR / LDR PSNR / CRF RMS: desk under-exposed 27.81 / 26.68 / 0.035 -> 28.10 / 27.90 "
        "/ 0.018 (LDR at 4 dt 24.02 -> 27.06); held-out gallery under-exposed 26.60 / 28.79 / "
        "0.045 -> 26.92 / 29.77 / 0.015, SSIM and LPIPS level or better; blur 29.95 -> 29.84, "
        "LDR and CRF level; the default recording 30.53 -> 30.72, LDR 27.96 -> 28.08, SSIM level "
        "(docs/benchmarks.md, session 34). Without event_follows_level (session 24) it lost "
        "on gallery at 173x130, 800 steps (28.02 -> 26.06), so it was no default then",
    )
    crf_monotone: bool = Field(True, description="monotone CRF parameterisation")
    crf_hidden: int = Field(32, ge=2, description="hidden units per CRF channel")
    use_eexp: bool = Field(True, description="model intra-exposure blur with E_exp (Eq. 7)")
    holdout_every: int = Field(
        0, ge=0, description="hold out every k-th frame for novel-view tests (0 = none)"
    )
    checkpoint_every: int = Field(500, ge=1, description="steps between checkpoints")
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
        raise EvhdrError(f"training setting {first_validation_error(exc)}.") from None
