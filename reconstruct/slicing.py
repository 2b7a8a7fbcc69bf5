"""Event slicing and accumulation, vectorised with numpy (searchsorted / bincount).

Intervals are half-open, [start, end), in int64 microseconds. Events are an EVENT_DTYPE array
sorted by t (capture.recording)."""

from __future__ import annotations

from bisect import bisect_left

import numpy as np

from capture.recording import polarity_steps


def search_time(events: np.ndarray, t_us) -> np.ndarray:
    """Index of the first event with t >= t_us, for each t_us (binary search on the strided
    ``t`` field: np.searchsorted would first copy the whole column)."""
    t = events["t"]
    return np.array([bisect_left(t, int(v)) for v in np.atleast_1d(t_us)], np.int64)


def interval_bounds(events: np.ndarray, starts: np.ndarray, ends: np.ndarray) -> np.ndarray:
    """[K, 2] index ranges (lo, hi) of the events with start <= t < end, for each interval."""
    return np.stack([search_time(events, starts), search_time(events, ends)], axis=1)


def _polarity_keys(events: np.ndarray, width: int) -> np.ndarray:
    """int32 key per event: 2 * (y * width + x) + (p > 0)."""
    key = events["y"].astype(np.int32)
    key *= width
    key += events["x"]
    key *= 2
    key += events["p"] > 0
    return key


def _signed_bincount(keys: np.ndarray, npix: int, signed: bool = True) -> np.ndarray:
    c = np.bincount(keys, minlength=2 * npix).reshape(npix, 2)
    return (c[:, 1] - c[:, 0] if signed else c[:, 1] + c[:, 0]).astype(np.int32)


def accumulate(events: np.ndarray, width: int, height: int) -> np.ndarray:
    """H x W int32 signed event count (sum of polarities) of the given events."""
    keys = _polarity_keys(events, width)
    return _signed_bincount(keys, width * height).reshape(height, width)


def consecutive_counts(
    events: np.ndarray, boundaries_us: np.ndarray, width: int, height: int, signed: bool = True
) -> np.ndarray:
    """[K-1, H, W] int32 signed counts between consecutive boundaries (K sorted timestamps):
    segment k is [boundaries[k], boundaries[k + 1]). With ``signed`` False, the number of
    events of either polarity instead (ON + OFF). One key pass over the events, then one
    bincount per segment on a contiguous slice."""
    idx = search_time(events, np.asarray(boundaries_us, np.int64))
    keys = _polarity_keys(events[idx[0] : idx[-1]], width)
    idx = idx - idx[0]
    npix = width * height
    out = np.empty((len(idx) - 1, height, width), np.int32)
    for k in range(len(idx) - 1):
        out[k] = _signed_bincount(keys[idx[k] : idx[k + 1]], npix, signed).reshape(height, width)
    return out


def last_events(
    events: np.ndarray, boundaries_us: np.ndarray, width: int, height: int
) -> tuple[np.ndarray, np.ndarray]:
    """Each pixel's last event before each boundary k (K sorted timestamps), counting the
    events in [boundaries[0], boundaries[k]) (the window the pairs' counts cover):

    - ages [K, H, W] int32: how long before the boundary, in microseconds, it fired; -1 where
      the pixel fired none there (always at k = 0). At such an event the pixel's log radiance
      sat exactly on its new reference level, so the count between boundaries i and j is
      exactly the log change between the pixel's last events before each (in thresholds),
      where the change between the boundaries themselves is that count give or take up to a
      threshold at each end;
    - polarity [K, H, W] int8: that event's polarity, +1 or -1; 0 where none. It tells on
      which side of its reference the level more likely sits at the boundary (above after a
      rise), so which way that threshold's worth of slack leans (see
      ``TrainConfig.event_polarity_offset``)."""
    b = np.asarray(boundaries_us, np.int64)
    idx = search_time(events, b)
    last_t = np.full(width * height, -1, np.int64)
    last_p = np.zeros(width * height, np.int8)
    ages = np.empty((len(b), height, width), np.int32)
    polarity = np.empty((len(b), height, width), np.int8)
    for k in range(len(b)):
        if k:
            ev = events[idx[k - 1] : idx[k]][::-1]  # newest first: np.unique keeps the first
            pix, newest = np.unique(ev["y"].astype(np.int64) * width + ev["x"], return_index=True)
            last_t[pix] = ev["t"][newest]
            last_p[pix] = np.where(ev["p"][newest] > 0, 1, -1)
        age = np.where(last_t >= 0, b[k] - last_t, -1)
        ages[k] = np.minimum(age, np.iinfo(np.int32).max).reshape(height, width)
        polarity[k] = last_p.reshape(height, width)
    return ages, polarity


def pair_counts(consecutive: np.ndarray, step: int) -> np.ndarray:
    """Counts between boundary i and i + step, from consecutive counts: [K-step, H, W]."""
    if step == 1:
        return consecutive
    csum = np.concatenate([np.zeros_like(consecutive[:1]), np.cumsum(consecutive, axis=0)])
    return csum[step:] - csum[:-step]


def exposure_blur(
    events: np.ndarray,
    start_us: int,
    exposure_us: int,
    width: int,
    height: int,
    theta: float,
    off_ratio: float = 1.0,
) -> np.ndarray:
    """The paper's Eq. 7 blur term, exactly: E = (1/dt) * integral over [s, s + dt) of
    exp(L(t)) dt, L(t) the log change the pixel's events since s add up to (piecewise constant
    between them): each ON event +theta_on, each OFF event -theta_off (``polarity_steps``; both
    theta when ``off_ratio`` is 1). Returns H x W float32; 1 where a pixel has no events.

    Telescoping form used: E = 1 + (1/dt) * sum_k (exp(L_k) - exp(L_{k-1})) * (s + dt - t_k),
    with L_k the log change just after the pixel's k-th event and L_0 = 0."""
    end = start_us + exposure_us
    lo, hi = search_time(events, [start_us, end])
    ev = events[lo:hi]
    out = np.ones(width * height, np.float64)
    if len(ev) == 0:
        return out.reshape(height, width).astype(np.float32)
    on, off = polarity_steps(theta, off_ratio)
    pix = ev["y"].astype(np.int64) * width + ev["x"]
    order = np.argsort(pix, kind="stable")  # by pixel, time order kept within a pixel
    pix, t = pix[order], ev["t"][order]
    step = np.where(ev["p"][order] > 0, on, -off)
    csum = np.cumsum(step)
    first = np.r_[True, pix[1:] != pix[:-1]]
    group_start = np.maximum.accumulate(np.where(first, np.arange(len(pix)), 0))
    base = np.where(group_start > 0, csum[group_start - 1], 0.0)
    after = csum - base
    gain = (np.exp(after) - np.exp(after - step)) * (end - t)
    out += np.bincount(pix, weights=gain, minlength=width * height) / exposure_us
    return out.reshape(height, width).astype(np.float32)


def exposure_blur_reference(
    events: np.ndarray,
    start_us: int,
    exposure_us: int,
    width: int,
    height: int,
    theta: float,
    off_ratio: float = 1.0,
) -> np.ndarray:
    """Slow, obviously correct twin of exposure_blur: a Python loop over events."""
    on, off = polarity_steps(theta, off_ratio)
    end = start_us + exposure_us
    level = np.zeros((height, width))
    last = np.full((height, width), float(start_us))
    acc = np.zeros((height, width))
    for e in events:
        if not start_us <= e["t"] < end:
            continue
        y, x = e["y"], e["x"]
        acc[y, x] += np.exp(level[y, x]) * (e["t"] - last[y, x])
        level[y, x] += on if e["p"] > 0 else -off
        last[y, x] = e["t"]
    acc += np.exp(level) * (end - last)
    return (acc / exposure_us).astype(np.float32)
