"""Settings of the slicing stage, validated on load."""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field


class SliceConfig(BaseModel):
    model_config = ConfigDict(extra="forbid")

    theta: float = Field(
        0.3,
        gt=0,
        description="the sensor's mean contrast threshold (log units), for E_exp and stored "
        "with the dataset for L_e (TrainConfig.theta None): it sets the field's log contrast, "
        "which frames of one exposure cannot tell, so give the sensor's own (the default "
        "recording made with 0.45: 30.87 dB sliced at 0.45, 23.17 at 0.3; docs/benchmarks.md, "
        "'A sensor whose threshold is not the one given')",
    )
    theta_off_ratio: float = Field(
        1.0,
        ge=0.25,
        le=4.0,
        description="the sensor's OFF threshold over its ON one, for E_exp (theta stays their "
        "mean): an ON event steps 2 theta / (1 + r) in log, an OFF one 2 theta r / (1 + r). "
        "Training learns r for the inter-frame events (train_summary.json's "
        "polarity_balance.off_over_on); that figure can be given here for a blurred recording. "
        "The poses' deblur keeps one threshold.",
    )
    pair_steps: list[int] = Field(
        [1, 2, 4, 8, 16],
        min_length=1,
        description="inter-frame pairs i -> i+k for each k listed (frames). Long windows carry "
        "a bright edge's whole log step to every pixel it swept, not only to the one or two "
        "pixels it crossed between neighbouring frames, so the step no longer hangs on how "
        "sharp the field renders the edge (EventNeRF samples long windows too); measured at "
        "173x130, 1500 steps: 1,2,4,8,16 rather than 1,2 gave +1.8 dB (desk) and +2.2 dB "
        "(studio). A step of at least the frame count is skipped with a warning.",
    )
    noise_filter: Literal["none", "refractory", "background-activity"] = Field(
        "none", description="event filter before slicing"
    )
    refractory_us: int = Field(1000, ge=0, description="refractory filter period, microseconds")
    ba_window_us: int = Field(2000, gt=0, description="background-activity window, microseconds")
    hot_pixel_sigmas: float = Field(
        10.0,
        gt=0,
        description="robust z-score of a pixel's event count above which it may be hot; it is "
        "hot only if it also fires 5x more than every pixel exactly two away (a busy edge "
        "fires with the pixels along it; adjacent hot pixels do not shield each other)",
    )
    undistort: bool = Field(True, description="resample frames and event maps to a pinhole")
    depth_range: tuple[float, float] | None = Field(
        None, description="near, far ray distance in pose units; None = from the poses file"
    )
    pose_tolerance_us: int = Field(
        1000, ge=0, description="a pose matches a frame when their timestamps differ by less"
    )
