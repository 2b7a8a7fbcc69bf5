"""What a user wants to know about a recording before processing it."""

from __future__ import annotations

import numpy as np

from capture.noise import MAX_NEIGHBOUR_CORRELATION, background_rate, hot_pixel_mask
from capture.recording import Recording


def summarize(rec: Recording) -> dict:
    """Plain-data summary of a recording (durations in seconds, rates per second)."""
    t0, t1 = rec.time_range_us()
    duration = (t1 - t0) * 1e-6
    streams = [
        s
        for s, present in (
            ("events", rec.has_events),
            ("frames", rec.has_frames),
            ("imu", len(rec.imu) > 0),
            ("triggers", len(rec.triggers) > 0),
        )
        if present
    ]
    out = {
        "camera": rec.camera_name,
        "serial": rec.serial,
        "resolution": f"{rec.width}x{rec.height}",
        "pixel_arrangement": rec.pixel_arrangement,
        # where it came from: evhdr's key in the file, else (capture.aedat4.guess_arrangement)
        # the frames' channels, else the camera's name
        "pixel_arrangement_from": (
            ("frames" if rec.has_frames else "camera name") if rec.arrangement_guessed else "file"
        ),
        "streams": streams,
        "start_us": t0,
        "duration_s": round(duration, 6),
        "frames": rec.n_frames,
        "events": int(len(rec.events)),
        "imu_samples": int(len(rec.imu)),
        "triggers": int(len(rec.triggers)),
    }
    if rec.n_frames > 1:
        out["frame_rate_hz"] = round(1e6 / float(np.median(np.diff(rec.frame_t_us))), 3)
    if rec.has_frames:
        out["exposure_us"] = [int(rec.frame_exposure_us.min()), int(rec.frame_exposure_us.max())]
        out["frame_dtype"] = str(rec.frames.dtype)
    if rec.has_events and duration > 0:
        out["event_rate_per_s"] = round(len(rec.events) / duration, 1)
        per_pixel = len(rec.events) / duration / (rec.width * rec.height)
        out["event_rate_per_pixel_hz"] = round(per_pixel, 4)
        out["positive_fraction"] = round(float(np.mean(rec.events["p"] > 0)), 4)
    if rec.has_events and rec.n_frames > 1:
        out.update(_sensor_noise(rec))
    return out


def _sensor_noise(rec: Recording) -> dict:
    """Hot pixels, and the background-activity rate where the frames show the scene still
    (capture.noise; the rate TrainConfig.event_noise_rate_hz asks for)."""
    w, h = rec.width, rec.height
    valid = ~hot_pixel_mask(rec.events, w, h)
    bg = background_rate(rec.frames_rgb(), rec.frame_t_us, rec.events, w, h, valid)
    return {
        "hot_pixels": int((~valid).sum()),
        "background_rate_hz": None if bg.rate_hz is None else round(bg.rate_hz, 4),
        "background_rate_share": round(bg.share, 4),
        "background_rate_neighbour_correlation": round(bg.neighbour_correlation, 4),
    }


def _arrangement_note(s: dict) -> str:
    """Why a file that does not record its pixel arrangement is read as it is."""
    src, colour = s.get("pixel_arrangement_from", "file"), s["pixel_arrangement"] == "RGGB"
    if src == "frames":
        kind = "colour frames: a DAVIS346C" if colour else "grey frames: a mono camera"
        return f" (not recorded in the file; its {kind})"
    if src == "camera name":
        return " (not recorded in the file; taken from the camera's name)"
    return ""


def _noise_line(s: dict) -> str:
    hot = f"{s['hot_pixels']} hot pixel{'' if s['hot_pixels'] == 1 else 's'}"
    if s["background_rate_hz"] is None:
        why = (
            "the parts the frames show still fire together: a motion the frames blur"
            if s["background_rate_neighbour_correlation"] > MAX_NEIGHBOUR_CORRELATION
            else "too little of the frames still, flat and well exposed"
        )
        return f"sensor noise    {hot}; background activity not measurable ({why})"
    return (
        f"sensor noise    {hot}; background activity <= {s['background_rate_hz']:.3g} per "
        f"pixel per second (read where the frames are still: "
        f"{100 * s['background_rate_share']:.1f}% of pixel-windows)"
    )


def format_summary(s: dict) -> str:
    lines = [
        f"camera          {s['camera']}" + (f" (serial {s['serial']})" if s["serial"] else ""),
        f"resolution      {s['resolution']}, pixel arrangement {s['pixel_arrangement']}"
        + _arrangement_note(s),
        f"streams         {', '.join(s['streams']) or 'none'}",
        f"duration        {s['duration_s']:.3f} s",
        f"frames          {s['frames']}"
        + (f" at {s['frame_rate_hz']:.2f} fps" if "frame_rate_hz" in s else ""),
    ]
    if "exposure_us" in s:
        lo, hi = s["exposure_us"]
        lines.append(
            f"exposure        {lo / 1000:.3f} ms"
            if lo == hi
            else f"exposure        {lo / 1000:.3f} - {hi / 1000:.3f} ms"
        )
    lines.append(
        f"events          {s['events']}"
        + (
            f" ({s['event_rate_per_s'] / 1e6:.3f} Mev/s, "
            f"{s['event_rate_per_pixel_hz']:.3g} per pixel per second, "
            f"{100 * s['positive_fraction']:.1f}% positive)"
            if "event_rate_per_s" in s
            else ""
        )
    )
    if "background_rate_hz" in s:
        lines.append(_noise_line(s))
    lines.append(f"imu samples     {s['imu_samples']}")
    lines.append(f"triggers        {s['triggers']}")
    return "\n".join(lines)
