"""The events a sensor sends on its own: hot pixels, found by their counts, and background
activity, read off a recording of a moving scene at pixels that the frames show still, flat and
well exposed, where the scene itself sends (almost) none.

A DAVIS pixel fires on its own now and then (leakage, shot noise in the dark): noise events of
either polarity, at a rate per pixel that a still scene shows directly. A moving scene mixes them
with its own; but between two consecutive frames a pixel whose neighbourhood keeps its log
intensity (within ``STILL_LOG``) and has no edge in it (a log range within ``FLAT_LOG``) can have
crossed a threshold only by a small change's chance (a change of a tenth of a 0.3 threshold fires
with about that chance), so its events there are the sensor's own. Sub-threshold changes still
fire some: the figure is an upper bound of the rate, close where the noise dominates (measured on
the simulator's desk: 0.17 for a true 0.1 Hz, 1.07 for 1 Hz, 5.03 for 5 Hz). Frames that blur a
fast motion smear a fine texture flat while it fires; such still-looking pixels fire with their
neighbours, which noise does not, and then no rate is given (docs/benchmarks.md, "Reading the
background activity off a moving recording").
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.ndimage import maximum_filter, minimum_filter, uniform_filter
from scipy.stats import poisson

STILL_LOG = 0.03  # largest change of a neighbourhood's log intensity between frames, still
FLAT_LOG = 0.05  # largest log range over the neighbourhood in either frame, flat
NEIGHBOURHOOD = 5  # pixels: the square a still, flat pixel's surroundings must share
EXPOSED = (0.05, 0.95)  # frame values (of the full scale) whose log the frames can tell
SILENT_P = 0.01  # a pixel is silent when noise alone sends more events with this chance
# pixel-seconds of still, flat pixels below which no rate is given: 0.1 Hz, a quiet sensor's
# rate, sends 10 events in 100 (a third of a count's scatter)
MIN_PIXEL_SECONDS = 100.0
# Noise events of neighbouring pixels are independent; the scene's come together. Where the
# frames blur a fast motion, its fine texture looks flat and still in them while it fires: the
# simulator's blurred desk, 0.1 Hz of noise, read 5.3 Hz there with its still cells' counts
# correlated 0.66 with their neighbours'; the recordings whose frames are sharp 0.16 at most
# (no noise) and 0.063 at most with the simulator's 0.1 Hz
MAX_NEIGHBOUR_CORRELATION = 0.3
MAX_WINDOWS = 200  # windows between consecutive frames read at most, spread over the recording


# A hot pixel fires on its own, or with one or two hot neighbours; a pixel on a moving
# high-contrast edge fires with the pixels along the edge, which cross the ring of pixels two
# away. Measured on the simulator's recordings (desk, gallery; 96x72 and 173x130), the pixels
# that the count test alone flags lie on such edges (an emitter's outline, object silhouettes)
# and fire at most 3.2x the busiest other pixel within two pixels (90% of them under 1.31x), and
# at most 1.96x the busiest pixel of the ring two away (desk, 173x130 and 346x260); a hot pixel
# fires orders of magnitude above its neighbours.
HOT_NEIGHBOUR_FACTOR = 5.0


def hot_pixel_mask(events: np.ndarray, width: int, height: int, sigmas: float = 10.0) -> np.ndarray:
    """H x W bool, True for pixels whose event count is an outlier (robust z-score above
    ``sigmas`` and more than 5x the median of active pixels) and also more than
    ``HOT_NEIGHBOUR_FACTOR`` times the count of every pixel exactly two away (the ring of the
    5 x 5 neighbourhood, which holds same-colour pixels). The ring skips the eight adjacent
    pixels, so hot pixels in pairs or 2 x 2 clusters are still found. Without the neighbourhood
    test the strongest edges were masked out, and with them the only events that carry a
    saturated emitter's contrast (desk over-exposed, 96x72: 181 pixels, the panel's outline;
    2.4 dB)."""
    counts = np.bincount(
        events["y"].astype(np.int64) * width + events["x"], minlength=width * height
    ).astype(float)
    active = counts[counts > 0]
    if len(active) < 10:
        return np.zeros((height, width), bool)
    med = np.median(active)
    mad = 1.4826 * np.median(np.abs(active - med)) + 1e-9
    hot = (counts - med) / mad > sigmas
    hot &= counts > 5 * med
    grid = counts.reshape(height, width)
    ring = np.ones((5, 5), bool)
    ring[1:4, 1:4] = False
    busiest = maximum_filter(grid, footprint=ring, mode="constant", cval=0.0)
    return hot.reshape(height, width) & (grid > HOT_NEIGHBOUR_FACTOR * busiest)


@dataclass(frozen=True)
class BackgroundRate:
    """What ``background_rate`` read: ``rate_hz`` events per pixel per second, over ``share``
    (0-1) of the pixel-windows between consecutive frames, ``pixel_seconds`` of them, ``events``
    counted there; ``neighbour_correlation`` the correlation of a cell's count with its eight
    neighbours' mean there. ``rate_hz`` is None when still, flat pixels make up less than
    MIN_PIXEL_SECONDS, or when they fire together (the correlation above
    MAX_NEIGHBOUR_CORRELATION)."""

    rate_hz: float | None
    share: float
    pixel_seconds: float
    events: int
    neighbour_correlation: float


def _log_grey(frame: np.ndarray, full: float) -> tuple[np.ndarray, np.ndarray]:
    """One frame [H, W, C] -> (log of its 3 x 3-smoothed grey level, [H, W]; where every channel
    is well exposed, [H, W] bool). The smoothing keeps frame noise out of the stillness test."""
    v = frame.astype(np.float64) / full
    exposed = (v.min(-1) > EXPOSED[0]) & (v.max(-1) < EXPOSED[1])
    grey = uniform_filter(v.mean(-1), 3)
    return np.log(np.maximum(grey, 1e-4)), exposed


def _log_range(log: np.ndarray) -> np.ndarray:
    return maximum_filter(log, NEIGHBOURHOOD) - minimum_filter(log, NEIGHBOURHOOD)


def background_rate(
    frames: np.ndarray,
    starts_us: np.ndarray,
    events: np.ndarray,
    width: int,
    height: int,
    valid: np.ndarray | None = None,
) -> BackgroundRate:
    """The background-activity rate from ``frames`` [N, H, W, C] (integer codes, or floats in
    0-1; RGB or one channel), their exposure starts ``starts_us`` [N] (sorted, us) and the
    ``events`` (EVENT_DTYPE, sorted by t) of a ``width`` x ``height`` sensor: the events between
    consecutive frame starts at pixels still, flat and well exposed in both frames, over those
    pixels' time (MAX_WINDOWS windows at most). ``valid`` [H, W] keeps hot pixels out (True =
    use). Two frames and one window's event counts in memory at a time."""
    full = float(np.iinfo(frames.dtype).max) if np.issubdtype(frames.dtype, np.integer) else 1.0
    bounds = np.searchsorted(events["t"], np.asarray(starts_us, np.int64))
    use = np.ones((height, width), bool) if valid is None else valid
    cells = n_events = 0
    seconds = 0.0
    moments = np.zeros(5)  # sums of c, b, c^2, b^2, c b: a cell's count, its neighbours' mean
    prev_k, prev = -1, None
    read = _windows(len(frames))
    for k in read:
        if prev_k != k - 1:  # the windows read are not consecutive
            prev = _log_grey(frames[k - 1], full)
        cur = _log_grey(frames[k], full)
        exposed = minimum_filter(prev[1] & cur[1], NEIGHBOURHOOD)
        still = maximum_filter(np.abs(cur[0] - prev[0]), NEIGHBOURHOOD) < STILL_LOG
        flat = np.maximum(_log_range(prev[0]), _log_range(cur[0])) < FLAT_LOG
        sel = exposed & still & flat & use
        ev = events[bounds[k - 1] : bounds[k]]
        counts = np.bincount(
            ev["y"].astype(np.int64) * width + ev["x"], minlength=width * height
        ).reshape(height, width)
        c = counts[sel].astype(np.float64)
        b = ((uniform_filter(counts.astype(np.float64), 3, mode="constant") * 9)[sel] - c) / 8
        moments += [c.sum(), b.sum(), c @ c, b @ b, c @ b]
        n = int(sel.sum())
        cells += n
        n_events += int(c.sum())
        seconds += n * (int(starts_us[k]) - int(starts_us[k - 1])) * 1e-6
        prev_k, prev = k, cur
    windows = len(read) * int(use.sum())
    corr = _correlation(moments, cells)
    measured = seconds >= MIN_PIXEL_SECONDS and corr <= MAX_NEIGHBOUR_CORRELATION
    return BackgroundRate(
        rate_hz=n_events / seconds if measured else None,
        share=cells / windows if windows else 0.0,
        pixel_seconds=seconds,
        events=n_events,
        neighbour_correlation=corr,
    )


def _windows(n_frames: int) -> np.ndarray:
    """The windows read (k: frames k - 1 to k): all, or MAX_WINDOWS spread over a long
    recording (a minute at 30 fps has 1800; 200 hold ample events and take a few seconds)."""
    k = np.arange(1, n_frames)
    if len(k) <= MAX_WINDOWS:
        return k
    return k[np.linspace(0, len(k) - 1, MAX_WINDOWS).round().astype(int)]


def _correlation(moments: np.ndarray, n: int) -> float:
    """Pearson's r of a cell's count and its neighbours' mean from their sums; 0 where either
    does not vary (no events, or noise too sparse to tell)."""
    if n < 2:
        return 0.0
    sc, sb, scc, sbb, scb = moments / n
    var_c, var_b = scc - sc * sc, sbb - sb * sb
    if var_c <= 0 or var_b <= 0:
        return 0.0
    return float((scb - sc * sb) / np.sqrt(var_c * var_b))


def silent_allowance(rate_hz: float | None, seconds: float) -> int:
    """The most events a pixel can send in ``seconds`` and still count as silent: more come from
    background activity alone with a chance under SILENT_P (0 without a rate)."""
    if not rate_hz or seconds <= 0:
        return 0
    return int(poisson.ppf(1.0 - SILENT_P, rate_hz * seconds))
