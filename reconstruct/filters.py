"""Optional event noise filtering before slicing (the hot-pixel mask: capture.noise)."""

from __future__ import annotations

from datetime import timedelta

import numpy as np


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
