"""Settings of the simulated DAVIS346C, validated on load; presets match the paper's three
datasets."""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationInfo, field_validator

from capture.errors import EvhdrError
from capture.sim.scene import BUILT_IN

PRESETS = ("over-exposed", "blur", "under-exposed", "none")


class SimConfig(BaseModel):
    """Every setting of one simulated recording (all written to the ground truth's meta.json)."""

    model_config = ConfigDict(extra="forbid")

    scene: str = Field(
        "desk", description="built-in scene: desk, studio, gallery (held out), calibration-board"
    )
    preset: Literal["over-exposed", "blur", "under-exposed", "none"] = Field(
        "over-exposed", description="exposure / motion preset (the paper's three datasets)"
    )
    duration_s: float = Field(2.0, gt=0, le=60, description="recording length, seconds")
    width: int = Field(346, ge=16, le=1280, description="sensor width, pixels")
    height: int = Field(260, ge=12, le=960, description="sensor height, pixels")
    fov_deg: float = Field(70.0, gt=10, lt=150, description="horizontal field of view, degrees")
    distortion: tuple[float, float, float, float] = Field(
        (0.0, 0.0, 0.0, 0.0), description="OpenCV k1, k2, p1, p2 of the simulated lens"
    )
    fps: float = Field(25.0, gt=0, le=200, description="frame rate, frames per second")
    exposure_us: int | None = Field(None, gt=0, description="exposure; None = the preset's")
    alternate_exposure: float = Field(
        1.0,
        gt=0,
        description="exposure multiplier of every other block of alternate_period frames "
        "(HDR-NeRF-style input; 1 = one exposure)",
    )
    alternate_period: int = Field(
        1,
        ge=1,
        description="frames per exposure block: 1 alternates every frame; 2 makes every other "
        "frame (a training set that holds out odd frames) alternate too",
    )
    gain: float | None = Field(None, gt=0, description="sensor gain; None = the preset's")
    crf: Literal["gamma2.2", "gamma5", "smooth", "linear"] = Field(
        "gamma2.2", description="response ('linear': a raw linear read-out, as a DAVIS's APS)"
    )
    read_noise: float = Field(0.002, ge=0, description="read noise, std in normalised exposure")
    full_well: float = Field(4000.0, gt=0, description="shot noise: electrons at saturation")
    mosaic_frames: bool = Field(
        True, description="frames pass through the RGGB mosaic and OpenCV demosaicing"
    )
    pixel_arrangement: Literal["RGGB", "MONO"] = Field(
        "RGGB",
        description="RGGB: a DAVIS346C (each pixel's events and frame value on its Bayer "
        "channel); MONO: a mono DAVIS346, every pixel seeing the scene's grey radiance (the "
        "mean of R, G and B, equal sensitivity), one-channel frames; its ground-truth HDR is "
        "that grey radiance in all three channels",
    )
    speed: float | None = Field(None, gt=0, description="trajectory speed; None = the preset's")
    shake_rad: float | None = Field(None, ge=0, description="hand shake, radians; None = preset's")
    render_hz: float | None = Field(
        None, gt=0, description="log-intensity sampling rate for events; None = the preset's"
    )
    theta: float = Field(0.3, gt=0, description="mean contrast threshold (log units)")
    theta_sigma: float = Field(0.03, ge=0, description="per-pixel threshold spread (log units)")
    theta_off_ratio: float = Field(
        1.0,
        ge=0.25,
        le=4.0,
        description="mean OFF threshold over mean ON threshold (their mean stays theta): a "
        "DAVIS's bias settings set the two apart, so a rise and an equal fall send different "
        "numbers of events",
    )
    refractory_us: float = Field(
        100.0, ge=0, description="how long a pixel is blind after each event it sends, microseconds"
    )
    noise_rate_hz: float = Field(0.1, ge=0, description="background activity per pixel, Hz")
    hot_pixel_sites: int = Field(
        0,
        ge=0,
        le=1000,
        description="hot-pixel sites, each one pixel or (one in two) two adjacent pixels that "
        "fire on their own at hot_pixel_rate_hz whatever the scene does; 0 = none",
    )
    hot_pixel_rate_hz: float = Field(1000.0, gt=0, description="events per second of a hot pixel")
    start_us: int = Field(1_700_000_000_000_000, ge=0, description="first timestamp, us")
    seed: int = Field(0, description="random seed; the output is deterministic for a seed")
    board: str = Field(
        "charuco:7x5:40mm:30mm:DICT_5X5_100",
        description="calibration-board scene: the board (the default of calibrate intrinsics)",
    )

    @field_validator("scene")
    @classmethod
    def _scene(cls, v: str) -> str:
        if v not in BUILT_IN:
            raise ValueError(f"no built-in scene {v!r}; use one of {', '.join(BUILT_IN)}")
        return v

    @field_validator("board")
    @classmethod
    def _board(cls, v: str) -> str:
        from calibrate.board import BoardSpec  # its sentence for a spec it cannot read

        try:
            BoardSpec.parse(v)
        except EvhdrError as e:
            raise ValueError(str(e).removesuffix(".")) from None
        return v

    @field_validator("hot_pixel_sites")
    @classmethod
    def _hot_pixel_sites(cls, v: int, info: ValidationInfo) -> int:
        w, h = info.data.get("width"), info.data.get("height")
        if w is not None and h is not None and v > (w // 6) * (h // 6):
            raise ValueError(
                f"at most {(w // 6) * (h // 6)} hot-pixel sites fit in {w} x {h} (one per "
                f"6 x 6 cell), not {v}; ask for fewer"
            )
        return v

    def resolved(self) -> dict:
        """Preset defaults filled in: exposure_us, gain, speed, render_hz."""
        p = {
            "over-exposed": dict(
                exposure_us=10_000, gain=1.0, speed=1.0, shake_rad=0.003, render_hz=200.0
            ),
            "blur": dict(exposure_us=30_000, gain=0.12, speed=2.5, shake_rad=0.05, render_hz=600.0),
            "under-exposed": dict(
                exposure_us=600, gain=1.0, speed=1.0, shake_rad=0.003, render_hz=200.0
            ),
            "none": dict(exposure_us=2_500, gain=1.0, speed=1.0, shake_rad=0.003, render_hz=200.0),
        }[self.preset]
        for k in p:
            v = getattr(self, k)
            if v is not None:
                p[k] = v
        if self.preset == "under-exposed" and self.read_noise == 0.002:
            p["read_noise"] = 0.006
        else:
            p["read_noise"] = self.read_noise
        return p
