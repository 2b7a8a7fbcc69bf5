import numpy as np
import pytest
from scipy.stats import poisson

from capture.noise import (
    MAX_NEIGHBOUR_CORRELATION,
    background_rate,
    hot_pixel_mask,
    silent_allowance,
)
from capture.recording import EVENT_DTYPE

W, H, N = 64, 48, 21  # pixels, frames
STARTS = np.arange(N, dtype=np.int64) * 50_000  # us: 20 fps


def _noise(rng, rate_hz: float, pixels: np.ndarray) -> np.ndarray:
    """Poisson events of random polarity at ``rate_hz`` at each of ``pixels`` [K, 2] (x, y)
    over the frames' span."""
    span_s = STARTS[-1] * 1e-6
    n = rng.poisson(rate_hz * span_s, len(pixels))
    ev = np.zeros(int(n.sum()), EVENT_DTYPE)
    ev["x"], ev["y"] = np.repeat(pixels[:, 0], n), np.repeat(pixels[:, 1], n)
    ev["t"] = rng.integers(0, STARTS[-1], len(ev))
    ev["p"] = rng.choice([-1, 1], len(ev))
    return ev


def _scene(rng) -> tuple[np.ndarray, np.ndarray]:
    """Frames [N, H, W, 3] uint8: a flat grey left half that stays, a right half whose stripes
    move a pixel a frame; and the right half's events: each of its pixels fires every frame."""
    frames = np.full((N, H, W, 3), 120, np.uint8)
    x = np.arange(W // 2, W)
    for k in range(N):
        frames[k, :, W // 2 :] = np.where(((x + k) // 3) % 2 == 0, 60, 200)[None, :, None]
    yy, xx = np.mgrid[0:H, W // 2 : W]
    moving = np.stack([xx.ravel(), yy.ravel()], 1)
    sig = np.zeros(len(moving) * (N - 1), EVENT_DTYPE)
    sig["x"] = np.tile(moving[:, 0], N - 1)
    sig["y"] = np.tile(moving[:, 1], N - 1)
    sig["t"] = np.repeat(STARTS[:-1] + 20_000, len(moving))
    sig["p"] = 1
    return frames, sig


def _all_pixels() -> np.ndarray:
    yy, xx = np.mgrid[0:H, 0:W]
    return np.stack([xx.ravel(), yy.ravel()], 1)


def _sorted(*parts: np.ndarray) -> np.ndarray:
    ev = np.concatenate(parts)
    return ev[np.argsort(ev["t"], kind="stable")]


def test_the_rate_is_read_where_the_frames_are_still_and_flat():
    # 3 Hz of noise everywhere, and a moving half that fires every frame (20 Hz a pixel): the
    # rate comes out the noise's, as it would not from all events
    rng = np.random.default_rng(0)
    frames, sig = _scene(rng)
    events = _sorted(sig, _noise(rng, 3.0, _all_pixels()))
    got = background_rate(frames, STARTS, events, W, H)
    assert got.rate_hz == pytest.approx(3.0, rel=0.1)
    assert 0.2 < got.share < 0.5  # most of the still half (its edge and borders left out)
    everything = len(events) / (STARTS[-1] * 1e-6) / (W * H)
    assert everything > 3 * got.rate_hz


def test_sixteen_bit_float_and_one_channel_frames_read_alike():
    # a DAVIS's frames may come as 16-bit codes, one channel (a mono camera), or floats
    rng = np.random.default_rng(7)
    frames, sig = _scene(rng)
    events = _sorted(sig, _noise(rng, 3.0, _all_pixels()))
    want = background_rate(frames, STARTS, events, W, H)
    for other in (frames.astype(np.uint16) * 257, frames / 255.0, frames[..., :1]):
        got = background_rate(other, STARTS, events, W, H)
        assert got.rate_hz == pytest.approx(want.rate_hz) and got.share == want.share


def test_no_still_flat_pixel_gives_no_rate():
    rng = np.random.default_rng(1)
    frames, sig = _scene(rng)
    frames[:, :, : W // 2] = frames[:, :, W // 2 :]  # the stripes move across the whole frame
    got = background_rate(frames, STARTS, _sorted(sig, _noise(rng, 3.0, _all_pixels())), W, H)
    assert got.rate_hz is None and got.share == 0.0 and got.events == 0
    assert got.pixel_seconds == 0.0


def test_still_looking_pixels_that_fire_together_give_no_rate():
    # a blurred fast motion: the left half looks flat and still in the frames, yet its 4 x 4
    # blocks fire together (a texture finer than the blur); independent noise on top does not
    # hide it. The correlation with the neighbours gives it away
    rng = np.random.default_rng(5)
    frames, sig = _scene(rng)
    parts = [sig, _noise(rng, 1.0, _all_pixels())]
    for k in range(N - 1):
        n = np.kron(rng.poisson(0.5, (H // 4, W // 8)), np.ones((4, 4), int))
        yy, xx = np.nonzero(n)
        ev = np.zeros(int(n.sum()), EVENT_DTYPE)
        ev["x"], ev["y"] = np.repeat(xx, n[yy, xx]), np.repeat(yy, n[yy, xx])
        ev["t"] = STARTS[k] + rng.integers(0, 50_000, len(ev))
        ev["p"] = 1
        parts.append(ev)
    got = background_rate(frames, STARTS, _sorted(*parts), W, H)
    assert got.rate_hz is None and got.neighbour_correlation > MAX_NEIGHBOUR_CORRELATION
    assert got.pixel_seconds > 100  # enough still pixels: the correlation alone refused
    quiet = background_rate(frames, STARTS, _sorted(*parts[:2]), W, H)
    assert abs(quiet.neighbour_correlation) < 0.1 and quiet.rate_hz is not None


def test_a_long_recording_is_read_over_spread_windows(monkeypatch):
    # 7 of the 20 windows, spread over the recording: the same rate from a third of the time
    import capture.noise

    rng = np.random.default_rng(6)
    frames, sig = _scene(rng)
    events = _sorted(sig, _noise(rng, 3.0, _all_pixels()))
    every = background_rate(frames, STARTS, events, W, H)
    monkeypatch.setattr(capture.noise, "MAX_WINDOWS", 7)
    spread = background_rate(frames, STARTS, events, W, H)
    assert spread.pixel_seconds == pytest.approx(every.pixel_seconds * 7 / 20, rel=0.05)
    assert spread.rate_hz == pytest.approx(3.0, rel=0.15)
    assert spread.share == pytest.approx(every.share, rel=0.05)


def test_too_few_still_pixel_seconds_give_no_rate():
    # two frames 50 ms apart: the still half's ~900 pixels watch 45 pixel-seconds, where a
    # quiet sensor (0.1 Hz) sends 4 or 5 events: too few to tell a rate from
    rng = np.random.default_rng(4)
    frames, sig = _scene(rng)
    events = _sorted(sig, _noise(rng, 3.0, _all_pixels()))
    two = background_rate(frames[:2], STARTS[:2], events, W, H)
    assert two.rate_hz is None and 0 < two.pixel_seconds < 100 and two.events > 0
    assert background_rate(frames, STARTS, events, W, H).pixel_seconds > 100


def test_clipped_or_dark_pixels_are_not_read():
    # noise only where the frame is clipped or black: those pixels say nothing of the rate,
    # since the frames cannot tell whether the scene changed there
    rng = np.random.default_rng(2)
    frames, sig = _scene(rng)
    frames[:, : H // 2, : W // 2] = 255
    frames[:, H // 2 :, : W // 2] = 0
    got = background_rate(frames, STARTS, _sorted(sig, _noise(rng, 3.0, _all_pixels())), W, H)
    assert got.rate_hz is None


def test_the_hot_pixel_mask_keeps_a_hot_pixel_out_of_the_rate():
    rng = np.random.default_rng(3)
    frames, sig = _scene(rng)
    hot = _noise(rng, 2000.0, np.array([[10, 20]]))
    events = _sorted(sig, _noise(rng, 1.0, _all_pixels()), hot)
    unmasked = background_rate(frames, STARTS, events, W, H)
    valid = ~hot_pixel_mask(events, W, H)
    assert not valid[20, 10] and valid.sum() == W * H - 1
    masked = background_rate(frames, STARTS, events, W, H, valid)
    assert masked.rate_hz == pytest.approx(1.0, rel=0.15)
    assert unmasked.rate_hz > 2 * masked.rate_hz


def test_the_simulators_background_activity_is_read_off_a_moving_recording(noisy_sim):
    # the simulated DAVIS346C films the moving desk; 2 Hz of noise are 2 of its 5 events per
    # pixel per second; the estimate is an upper bound (small changes fire some). Without the
    # hot-pixel mask its hot pixels would count where they lie in a still region
    rec = noisy_sim["sim"].recording
    w, h = rec.width, rec.height
    valid = ~hot_pixel_mask(rec.events, w, h)
    got = background_rate(rec.frames_rgb(), rec.frame_t_us, rec.events, w, h, valid)
    everything = len(rec.events) / noisy_sim["config"].duration_s / (w * h)
    assert 1.8 < got.rate_hz < 2.5 and everything > 4.0


def test_silent_allowance_is_what_noise_alone_exceeds_with_one_chance_in_a_hundred():
    assert silent_allowance(None, 2.0) == 0 and silent_allowance(0.0, 2.0) == 0
    assert silent_allowance(5.0, 0.0) == 0
    for rate, seconds in ((0.1, 2.0), (5.0, 2.0), (1.0, 30.0)):
        q = silent_allowance(rate, seconds)
        lam = rate * seconds
        assert poisson.sf(q, lam) <= 0.01 < poisson.sf(q - 1, lam)


def test_hot_pixel_mask_finds_the_outlier():
    rng = np.random.default_rng(0)
    n = 20000
    ev = np.zeros(n + 5000, EVENT_DTYPE)
    ev["x"][:n] = rng.integers(0, 20, n)
    ev["y"][:n] = rng.integers(0, 10, n)
    ev["x"][n:], ev["y"][n:] = 7, 3
    hot = hot_pixel_mask(ev, 20, 10)
    assert hot[3, 7] and hot.sum() == 1


def test_hot_pixel_mask_spares_a_busy_edge():
    """A bright edge sweeping over columns 8-9 makes those pixels fire far more than the rest
    of the sensor, like an emitter's outline; they fire with their neighbours, so they are
    not hot. A pixel that fires alone beside the edge still is."""
    rng = np.random.default_rng(0)
    n, m = 20000, 30000
    ev = np.zeros(n + m + 3000, EVENT_DTYPE)
    ev["x"][:n] = rng.integers(0, 20, n)
    ev["y"][:n] = rng.integers(0, 10, n)
    ev["x"][n : n + m] = rng.integers(8, 10, m)  # ~1500 events per edge pixel, ~100 elsewhere
    ev["y"][n : n + m] = rng.integers(0, 10, m)
    ev["x"][n + m :], ev["y"][n + m :] = 3, 5  # a hot pixel: ~3100 events, no busy neighbour
    hot = hot_pixel_mask(ev, 20, 10)
    assert hot[5, 3] and hot.sum() == 1


def test_hot_pixel_mask_finds_an_adjacent_pair():
    """Two adjacent hot pixels each fire as much as the other; the neighbourhood test compares
    a pixel with the ring two away, so the pair does not hide itself."""
    rng = np.random.default_rng(0)
    n = 20000
    ev = np.zeros(n + 6000, EVENT_DTYPE)
    ev["x"][:n] = rng.integers(0, 20, n)
    ev["y"][:n] = rng.integers(0, 10, n)
    ev["x"][n:], ev["y"][n:] = np.repeat([3, 4], 3000), 5
    hot = hot_pixel_mask(ev, 20, 10)
    assert hot[5, 3] and hot[5, 4] and hot.sum() == 2
