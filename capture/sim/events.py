"""ESIM / v2e-style colour event generation.

Each pixel fires on the log of its own RGGB channel. Between two renders the log intensity is
taken as linear in time, so crossing times are interpolated inside the render interval. Every
pixel has its own positive and negative contrast threshold, drawn once around their means
(theta on average; a sensor's biases can set the two apart, ``theta_off_ratio``). A pixel is
refractory for ``refractory_us`` after each event it sends (the sensor holds the pixel in reset
for that time): a crossing sooner than that after the pixel's last sent event is dropped, and
its reference level still moves, as on the sensor. (Until session 44 the window ran from the
previous crossing, sent or dropped, so a steady ramp with crossings closer than the period sent
one event and then none; no sensor does that.)
Background-activity noise adds Poisson events of random polarity, and hot pixels fire on their
own at a high rate, one pixel or two adjacent ones at each site."""

from __future__ import annotations

import numpy as np

from capture.recording import EVENT_DTYPE, polarity_steps

# Radiance floor inside the log (the photoreceptor's dark current). The DAVIS346's event pixels
# span about 120 dB against the frames' 56.7 dB (iniVation's datasheet), so the floor sits far
# below the darkest level a frame resolves: 1e-5 is ~92 dB under the radiance that saturates a
# 10 ms frame (X_WHITE / 0.01 s = 0.4). (It was 1e-3, 52 dB under: inside the frames' range,
# which blunted the events' contrast in every shadow, unlike the sensor.)
LOG_EPS = 1e-5


def log_intensity(radiance_c: np.ndarray) -> np.ndarray:
    """Radiance of each pixel's own channel -> log intensity the pixel compares."""
    return np.log(radiance_c.astype(np.float64) + LOG_EPS)


def log_intensity_along(
    scene, origins: np.ndarray, dirs: np.ndarray, channel: np.ndarray
) -> np.ndarray:
    """What a simulated pixel compares (``log_intensity`` of its own channel) along each ray:
    origins, dirs [S, 3] world frame (dirs unit), channel [S] (0 R, 1 G, 2 B) -> [S] float64.
    The ground truth of an event count's log change, for checks of how the events read."""
    out = np.empty(len(origins))
    for k in range(len(origins)):  # Scene.render takes rays from one origin at a time
        rgb, _ = scene.render(np.asarray(origins[k], np.float64), np.asarray(dirs[k : k + 1]))
        out[k] = log_intensity(rgb[0, int(channel[k])])
    return out


class EventGenerator:
    """Feed it (time, per-pixel log intensity) in time order; collect events with ``events()``."""

    def __init__(
        self,
        log0: np.ndarray,  # H x W log intensity at t0
        t0_us: float,
        rng: np.random.Generator,
        theta: float = 0.3,
        theta_sigma: float = 0.03,
        refractory_us: float = 100.0,
        theta_off_ratio: float = 1.0,
    ) -> None:
        self.h, self.w = log0.shape
        n = log0.size
        self.ref = log0.ravel().copy()
        self.last = np.full(n, t0_us - 1e9)
        self.t = t0_us
        self.log = log0.ravel().copy()
        # the ON and OFF thresholds' means: theta their mean, OFF / ON = theta_off_ratio
        on, off = polarity_steps(theta, theta_off_ratio)
        self.cp = np.clip(rng.normal(on, theta_sigma, n), 0.05, None)
        self.cn = np.clip(rng.normal(off, theta_sigma, n), 0.05, None)
        self.refractory = refractory_us
        self._chunks: list[np.ndarray] = []

    def step(self, t_us: float, log: np.ndarray) -> None:
        log = log.ravel()
        d = log - self.ref
        n_up = np.floor(np.maximum(d, 0) / self.cp).astype(np.int64)
        n_dn = np.floor(np.maximum(-d, 0) / self.cn).astype(np.int64)
        for n, c, sign in ((n_up, self.cp, 1), (n_dn, self.cn, -1)):
            pix = np.nonzero(n)[0]
            if len(pix) == 0:
                continue
            counts = n[pix]
            rep = np.repeat(pix, counts)
            k = np.arange(len(rep)) - np.repeat(np.cumsum(counts) - counts, counts) + 1
            level = self.ref[rep] + sign * k * c[rep]
            slope = log[rep] - self.log[rep]
            with np.errstate(divide="ignore", invalid="ignore"):
                frac = np.where(slope != 0, (level - self.log[rep]) / slope, 1.0)
            times = self.t + np.clip(frac, 0, 1) * (t_us - self.t)
            ev = np.zeros(len(rep), EVENT_DTYPE)
            ev["t"] = np.round(times).astype(np.int64)
            ev["x"] = rep % self.w
            ev["y"] = rep // self.w
            ev["p"] = sign
            self._chunks.append(ev[self._refractory(pix, counts, times)])
            self.ref[pix] += sign * counts * c[pix]
        self.t = t_us
        self.log = log.copy()

    def _refractory(self, pix: np.ndarray, counts: np.ndarray, times: np.ndarray) -> np.ndarray:
        """Which crossings the pixels send: pix [P] with counts [P] crossings each, their times
        [sum(counts)] in microseconds grouped by pixel and increasing within a group -> bool mask.
        A crossing is sent when it comes ``refractory`` or more after the pixel's last sent
        event; the loop runs over a group's k-th crossing (a few per render step), vectorised
        over the pixels."""
        keep = np.zeros(len(times), bool)
        start = np.cumsum(counts) - counts
        last = self.last[pix].copy()
        for k in range(int(counts.max(initial=0))):
            g = np.nonzero(counts > k)[0]
            rows = start[g] + k
            sent = times[rows] - last[g] >= self.refractory
            keep[rows] = sent
            last[g] = np.where(sent, times[rows], last[g])
        self.last[pix] = last
        return keep

    def events(self) -> np.ndarray:
        """All events so far, sorted by time."""
        if not self._chunks:
            return np.zeros(0, EVENT_DTYPE)
        ev = np.concatenate(self._chunks)
        return ev[np.argsort(ev["t"], kind="stable")]


def background_activity(
    rng: np.random.Generator, w: int, h: int, t0_us: int, t1_us: int, rate_hz: float
) -> np.ndarray:
    """Poisson noise events: ``rate_hz`` per pixel, uniform in time, random polarity."""
    n = rng.poisson(rate_hz * w * h * (t1_us - t0_us) * 1e-6)
    ev = np.zeros(n, EVENT_DTYPE)
    ev["t"] = rng.integers(t0_us, t1_us, n)
    ev["x"] = rng.integers(0, w, n)
    ev["y"] = rng.integers(0, h, n)
    ev["p"] = rng.choice(np.array([-1, 1], np.int8), n)
    return ev[np.argsort(ev["t"], kind="stable")]


def hot_pixels(
    rng: np.random.Generator,
    w: int,
    h: int,
    t0_us: int,
    t1_us: int,
    sites: int,
    rate_hz: float,
) -> tuple[np.ndarray, np.ndarray]:
    """Events of ``sites`` hot-pixel sites, each a single pixel or (one in two) a pair of
    horizontally adjacent pixels, every hot pixel firing Poisson events at ``rate_hz`` of random
    polarity whatever the scene does. Sites lie in distinct 6 x 6 cells, at least four pixels
    apart (at most one site per cell; SimConfig refuses more). Returns
    (events sorted by time, K x 2 int (x, y) of the hot pixels)."""
    cols, rows = w // 6, h // 6
    cells = rng.choice(cols * rows, min(sites, cols * rows), replace=False)
    xs = 6 * (cells % cols) + rng.integers(0, 2, len(cells))
    ys = 6 * (cells // cols) + rng.integers(0, 2, len(cells))
    pair = rng.random(len(cells)) < 0.5
    xy = np.concatenate([np.stack([xs, ys], 1), np.stack([xs + 1, ys], 1)[pair]])
    n = rng.poisson(rate_hz * (t1_us - t0_us) * 1e-6, len(xy))
    ev = np.zeros(int(n.sum()), EVENT_DTYPE)
    ev["t"] = rng.integers(t0_us, t1_us, len(ev))
    ev["x"], ev["y"] = np.repeat(xy[:, 0], n), np.repeat(xy[:, 1], n)
    ev["p"] = rng.choice(np.array([-1, 1], np.int8), len(ev))
    return ev[np.argsort(ev["t"], kind="stable")], xy
