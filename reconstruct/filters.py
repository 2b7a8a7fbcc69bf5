"""Optional event noise filtering before slicing, and the hot-pixel mask."""

from __future__ import annotations

from datetime import timedelta

import numpy as np
from scipy.ndimage import maximum_filter


def refractory_filter(events: np.ndarray, width: int, refractory_us: int) -> np.ndarray:
    """Drop events that follow the previous event at the same pixel by less than
    ``refractory_us`` (vectorised: sort by pixel, difference the times). The previous event
    counts whether it was kept or dropped, as in dv-processing's ``RefractoryPeriodFilter``
    (its C++ ``retain`` refreshes the pixel's time on every event; the Python binding does not
    expose it): a pixel that fires faster than the period keeps only its first event."""
    if len(events) < 2 or refractory_us <= 0:
        return events
    pix = events["y"].astype(np.int64) * width + events["x"]
    order = np.argsort(pix, kind="stable")
    p, t = pix[order], events["t"][order]
    keep_sorted = np.r_[True, (p[1:] != p[:-1]) | (np.diff(t) >= refractory_us)]
    keep = np.empty(len(events), bool)
    keep[order] = keep_sorted
    return events[keep]


def background_activity_filter(
    events: np.ndarray, width: int, height: int, window_us: int = 2000
) -> np.ndarray:
    """dv-processing's BackgroundActivityNoiseFilter (an event is kept when a neighbour fired
    within ``window_us``). Converts through dv.EventStore: about 1 us per event."""
    import dv_processing as dv

    from capture.aedat4 import to_event_store

    store = to_event_store(events)
    f = dv.noise.BackgroundActivityNoiseFilter((width, height), timedelta(microseconds=window_us))
    f.accept(store)
    out = f.generateEvents().numpy()
    ev = np.zeros(len(out), events.dtype)
    ev["t"], ev["x"], ev["y"] = out["timestamp"], out["x"], out["y"]
    ev["p"] = np.where(out["polarity"] > 0, 1, -1)
    return ev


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
