"""Live capture from a DAVIS346C through dv-processing 2.x (``dv.io.camera``), and device
listing (dv-processing's discovery plus pyusb, so a camera that cannot be opened still shows).

The camera object is the only boundary replaced in tests: ``capture_davis`` takes an
``open_camera`` callable."""

from __future__ import annotations

import time
from datetime import timedelta
from pathlib import Path
from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_validator

from capture.aedat4 import events_from_dv, imu_from_dv, triggers_from_dv
from capture.errors import EvhdrError
from capture.live import CaptureResult, Chunk, StopFlag, capture_loop, write_sidecar
from capture.recording import block_exposure_us

INIVATION_VENDOR = 0x152A
UDEV_RULE = (
    'SUBSYSTEM=="usb", ATTR{idVendor}=="152a", MODE="0666"  '
    "(in /etc/udev/rules.d/65-inivation.rules, then: sudo udevadm control --reload "
    "&& sudo udevadm trigger, and replug the camera)"
)


class CaptureSettings(BaseModel):
    """Camera settings for a recording (the capture section of pipeline.yaml)."""

    model_config = ConfigDict(extra="forbid")

    exposure_us: int = Field(10_000, gt=0, description="fixed exposure (auto-exposure is off)")
    alternate_exposure: float = Field(
        1.0,
        gt=0,
        description="exposure multiplier of every other block of alternate_period frames, set "
        "on the camera after each block (1 = one exposure): frames at two exposures, as the "
        "HDR-NeRF-style baseline and a learned threshold (TrainConfig.event_threshold_learned) "
        "need; each frame's exposure is recorded as the camera reports it, so a setting that "
        "lands a frame late changes no label",
    )
    alternate_period: int = Field(
        1, ge=1, description="frames per exposure block (2: every other frame alternates too)"
    )
    frame_interval_us: int = Field(33_333, gt=0, description="time between frames")
    auto_exposure: bool = Field(False, description="the method needs a known exposure: off")
    color_mode: Literal["DEFAULT", "GRAYSCALE"] = Field(
        "DEFAULT",
        description="dv DAVIS ColorMode: DEFAULT (colour frames on a DAVIS346C, grey on a mono "
        "DAVIS346) or GRAYSCALE (grey frames; refused on a colour camera, whose events see "
        "their Bayer channels)",
    )
    imu: bool = Field(True, description="record the IMU")
    ba_filter_us: int | None = Field(
        None, gt=0, description="hardware background-activity filter window; None = off"
    )
    biases: dict[str, tuple[int, int]] = Field(
        default_factory=dict,
        description="DAVIS346 coarse/fine biases by dv name, e.g. {'OnBn': [5, 255]}",
    )

    @model_validator(mode="after")
    def _one_exposure_rule(self) -> CaptureSettings:
        if self.auto_exposure and self.alternate_exposure != 1.0:
            raise ValueError(
                "auto_exposure and alternate_exposure exclude each other: alternating exposures "
                "are set by evhdr, so leave auto-exposure off"
            )
        return self


def open_davis(serial: str | None = None):
    """Open a DAVIS with dv-processing; its errors become one clear sentence."""
    import dv_processing as dv

    try:
        return dv.io.camera.DAVIS(serial) if serial else dv.io.camera.DAVIS()
    except IndexError:
        raise EvhdrError(
            "no DAVIS camera found; plug it in (USB 3 port) and check `evhdr devices`."
        ) from None
    except RuntimeError as exc:
        raise EvhdrError(_open_error(str(exc), serial)) from None


def _open_error(text: str, serial: str | None) -> str:
    t = text.upper()
    if "ACCESS" in t or "PERMISSION" in t:
        return f"the camera is present but access is denied; add the udev rule {UDEV_RULE}."
    if "BUSY" in t:
        return "the camera is busy: another program (DV, another evhdr) has it open; close it."
    if serial:
        return f"no DAVIS camera with serial {serial}; `evhdr devices` lists the connected ones."
    return f"the DAVIS camera could not be opened ({text.strip().splitlines()[0]})."


def apply_settings(camera, s: CaptureSettings) -> dict:
    """Set what was asked; return what the camera reports back."""
    import dv_processing as dv

    camera.setAutoExposure(s.auto_exposure)
    camera.setExposureDuration(timedelta(microseconds=s.exposure_us))
    camera.setFrameInterval(timedelta(microseconds=s.frame_interval_us))
    camera.setColorMode(getattr(dv.io.camera.DAVIS.ColorMode, s.color_mode))
    camera.setImuRunningAccelerometer(s.imu)
    camera.setImuRunningGyroscope(s.imu)
    if s.ba_filter_us:
        camera.setBackgroundActivityFilter(s.ba_filter_us // 250)  # dv takes units of 250 us
    for name, (coarse, fine) in s.biases.items():
        bias = getattr(dv.io.camera.DAVIS.Davis346BiasCF, name)
        camera.setDavis346BiasCoarseFine(bias, coarse, fine)
    return {
        "auto_exposure": bool(camera.getAutoExposure()),
        "exposure_us": camera.getExposureDuration() // timedelta(microseconds=1),
        "frame_interval_us": camera.getFrameInterval() // timedelta(microseconds=1),
    }


class DavisSource:
    """The capture loop's Source over a dv-processing camera; with ``settings`` that alternate
    the exposure, it sets the next frame's exposure after each frame it reads."""

    def __init__(self, camera, settings: CaptureSettings | None = None) -> None:
        self.camera = camera
        self.settings = settings or CaptureSettings()
        self.frames_read = 0
        self.camera_name = camera.getCameraName()
        w, h = camera.getEventResolution()
        self.width, self.height = int(w), int(h)
        self.pixel_arrangement = _arrangement(camera)
        self._reason = "camera disconnected"

    def read(self) -> Chunk | None:
        cam = self.camera
        if not cam.isRunning():
            return None
        ev = []
        while (b := cam.getNextEventBatch()) is not None:
            ev.append(b.numpy())
        frames = []
        while (f := cam.getNextFrame()) is not None:
            frames.append(
                (np.asarray(f.image), int(f.timestamp), f.exposure // timedelta(microseconds=1))
            )
            self._next_exposure()
        imu = [m for b in iter(cam.getNextImuBatch, None) for m in b]
        trig = [t for b in iter(cam.getNextTriggerBatch, None) for t in b]
        if not (ev or frames or imu or trig):
            time.sleep(0.001)
        return Chunk(
            events=events_from_dv(ev),
            frames=frames,
            imu=imu_from_dv(imu),
            triggers=triggers_from_dv(trig),
        )

    def end_reason(self) -> str:
        return self._reason

    def _next_exposure(self) -> None:
        """After a frame: the exposure of the next frame's block, set where it changes."""
        s, k = self.settings, self.frames_read
        self.frames_read += 1
        if s.alternate_exposure == 1.0 or (k + 1) % s.alternate_period:
            return
        us = block_exposure_us(k + 1, s.exposure_us, s.alternate_exposure, s.alternate_period)
        self.camera.setExposureDuration(timedelta(microseconds=us))


def _arrangement(camera) -> str:
    try:
        name = str(camera.getPixelArrangementEvents()).upper()
    except Exception:
        name = ""
    return "MONO" if "MONO" in name else "RGGB"


def capture_davis(
    output: str | Path,
    duration: str | None = "6s",
    serial: str | None = None,
    settings: CaptureSettings | None = None,
    open_camera=open_davis,
    status: bool = True,
) -> CaptureResult:
    """Record until the duration, Ctrl-C / SIGTERM or an unplug; the file always reads back.
    Writes ``<output>.json`` beside it: settings asked, settings reported, camera, counts."""
    import dv_processing as dv

    from capture.units import parse_duration_us

    settings = settings or CaptureSettings()
    dur = parse_duration_us(duration) if duration else None
    camera = open_camera(serial)
    if settings.color_mode == "GRAYSCALE" and _arrangement(camera) == "RGGB":
        raise EvhdrError(
            "colour mode GRAYSCALE (--color-mode, or capture.color_mode) on a colour DAVIS346C "
            "records grey frames while its events stay on their Bayer channels, which evhdr "
            "cannot model; record with DEFAULT."
        )
    reported = apply_settings(camera, settings)
    info = {
        "camera": camera.getCameraName(),
        "serial": _safe(camera.getSerialNumber),
        "firmware": _safe(camera.getFirmwareVersion),
        "usb": _safe(camera.getConnectionSpeed),
        "settings_asked": settings.model_dump(),
        "settings_reported": reported,
        "dv_processing": dv.__version__,
        "start_unix": time.time(),
    }
    usb = str(info["usb"]).upper()  # dv's libusb_speed: ...HIGH = USB 2, ...SUPER = USB 3
    if "HIGH" in usb or "FULL" in usb:
        print("warning: the camera is on a USB 2 link; use a USB 3 port to avoid dropped data.")
    source = DavisSource(camera, settings)
    with StopFlag() as stop:
        result = capture_loop(source, output, dur, stop, status=status)
    write_sidecar(result, info)
    print(result.summary())
    return result


def _safe(fn):
    try:
        return str(fn())
    except Exception:
        return "unknown"


def list_devices() -> list[dict]:
    """Connected iniVation cameras: those dv-processing can open, and every USB device of
    vendor 0x152A (pyusb), with the reason one cannot be opened."""
    import dv_processing as dv

    found = []
    try:
        for d in dv.io.camera.discover():
            found.append(
                {
                    "name": str(getattr(d, "cameraModel", "camera")),
                    "serial": str(getattr(d, "serialNumber", "")),
                    "status": "ok",
                }
            )
    except Exception as exc:
        found.append({"name": "dv-processing discovery", "serial": "", "status": f"failed: {exc}"})
    try:
        import usb.core

        for dev in usb.core.find(find_all=True, idVendor=INIVATION_VENDOR) or []:
            serial = ""
            try:
                serial = usb.util.get_string(dev, dev.iSerialNumber) or ""
                status = "ok"
            except (usb.core.USBError, ValueError) as exc:
                status = (
                    "access denied: add the udev rule " + UDEV_RULE
                    if "Access denied" in str(exc) or "13" in str(exc)
                    else str(exc)
                )
            if not any(f["serial"] == serial and serial for f in found):
                found.append(
                    {
                        "name": f"USB {dev.idVendor:04x}:{dev.idProduct:04x}",
                        "serial": serial,
                        "status": status,
                    }
                )
    except Exception as exc:  # no libusb backend on this machine
        found.append({"name": "pyusb", "serial": "", "status": f"unavailable: {exc}"})
    return found
