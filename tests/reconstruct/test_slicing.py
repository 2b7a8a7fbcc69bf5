import numpy as np
import pytest

from capture.recording import EVENT_DTYPE
from reconstruct.slicing import (
    accumulate,
    consecutive_counts,
    exposure_blur,
    exposure_blur_reference,
    interval_bounds,
    last_events,
    pair_counts,
)


def _ev(rows):
    ev = np.zeros(len(rows), EVENT_DTYPE)
    for i, (t, x, y, p) in enumerate(rows):
        ev[i] = (t, x, y, p)
    return ev


def test_interval_bounds_half_open_at_boundaries():
    ev = _ev([(t, 0, 0, 1) for t in [0, 10, 10, 20, 30]])
    b = interval_bounds(ev, np.array([10, 20]), np.array([20, 31]))
    assert b.tolist() == [[1, 3], [3, 5]]  # t=10 in the first, t=20 in the second, not both


def test_accumulate_signed():
    ev = _ev([(1, 0, 0, 1), (2, 0, 0, 1), (3, 1, 0, -1), (4, 0, 1, 1)])
    assert accumulate(ev, 2, 2).tolist() == [[2, -1], [1, 0]]


def test_consecutive_counts_boundary_events_go_to_later_interval():
    ev = _ev([(0, 0, 0, 1), (5, 0, 0, 1), (10, 0, 0, -1), (19, 1, 0, 1), (20, 1, 0, 1)])
    c = consecutive_counts(ev, np.array([0, 10, 20]), 2, 1)
    assert c[:, 0, :].tolist() == [[2, 0], [-1, 1]]  # the event at t=20 lies outside
    assert pair_counts(c, 2)[0, 0].tolist() == [1, 1]


def test_unsigned_counts_give_each_pixels_events_of_either_polarity():
    ev = _ev([(0, 0, 0, 1), (5, 0, 0, -1), (6, 0, 0, 1), (12, 1, 0, -1), (14, 0, 0, -1)])
    total = consecutive_counts(ev, np.array([0, 10, 20]), 2, 1, signed=False)
    signed = consecutive_counts(ev, np.array([0, 10, 20]), 2, 1)
    assert total[:, 0, :].tolist() == [[3, 0], [1, 1]]  # ON + OFF, where the net is 1, -1, -1
    assert signed[:, 0, :].tolist() == [[1, 0], [-1, -1]]
    assert pair_counts(total, 2)[0, 0].tolist() == [4, 1]


def test_exposure_blur_closed_form():
    theta, s, dt = 0.3, 100, 1000
    # pixel (0,0): +1 at 25% of the exposure, +1 at 50%: E = .25 + .25 e^.3 + .5 e^.6
    # pixel (1,0): one -1 exactly at the start (counted) -> E = e^-.3
    # pixel (2,0): an event exactly at the end (excluded) -> 1
    ev = _ev([(s, 1, 0, -1), (s + 250, 0, 0, 1), (s + 500, 0, 0, 1), (s + dt, 2, 0, 1)])
    e = exposure_blur(ev, s, dt, 3, 1, theta)
    expected = [0.25 + 0.25 * np.exp(0.3) + 0.5 * np.exp(0.6), np.exp(-0.3), 1.0]
    assert np.allclose(e[0], expected, rtol=1e-6)
    # OFF thresholds 1.5x the ON ones, their mean 0.3: an ON event steps 0.24, an OFF one 0.36
    e = exposure_blur(ev, s, dt, 3, 1, theta, off_ratio=1.5)
    expected = [0.25 + 0.25 * np.exp(0.24) + 0.5 * np.exp(0.48), np.exp(-0.36), 1.0]
    assert np.allclose(e[0], expected, rtol=1e-6)


@pytest.mark.parametrize("off_ratio", [1.0, 1.5])
def test_exposure_blur_matches_reference_loop(off_ratio):
    rng = np.random.default_rng(0)
    n = 3000
    ev = np.zeros(n, EVENT_DTYPE)
    ev["t"] = np.sort(rng.integers(0, 2000, n))
    ev["x"] = rng.integers(0, 7, n)
    ev["y"] = rng.integers(0, 5, n)
    ev["p"] = rng.choice([-1, 1], n)
    fast = exposure_blur(ev, 300, 1200, 7, 5, 0.25, off_ratio)
    slow = exposure_blur_reference(ev, 300, 1200, 7, 5, 0.25, off_ratio)
    assert np.allclose(fast, slow, rtol=1e-5)


def test_last_events_give_the_last_event_before_each_boundary_since_the_first():
    # pixel (0,0): events at 5 (+) and 12 (-); pixel (1,0): one at 10 (-), exactly on a
    # boundary; an event before the first boundary does not count
    ev = _ev([(-3, 1, 0, 1), (5, 0, 0, 1), (10, 1, 0, -1), (12, 0, 0, -1), (25, 0, 0, 1)])
    a, p = last_events(ev, np.array([0, 10, 20]), 2, 1)
    assert a[:, 0, :].tolist() == [[-1, -1], [5, -1], [8, 10]]
    assert p[:, 0, :].tolist() == [[0, 0], [1, 0], [-1, -1]]
    assert a.dtype == np.int32 and p.dtype == np.int8
    # the count between boundaries is the sum over (last event before i, last before j]
    c = consecutive_counts(ev, np.array([0, 10, 20]), 2, 1)
    assert c[1, 0].tolist() == [-1, -1]


def test_last_events_match_a_loop_over_random_events():
    rng = np.random.default_rng(3)
    n = 3000
    ev = np.zeros(n, EVENT_DTYPE)
    ev["t"] = np.sort(rng.integers(0, 5000, n))
    ev["x"], ev["y"] = rng.integers(0, 6, n), rng.integers(0, 4, n)
    ev["p"] = rng.choice([-1, 1], n)
    bounds = np.array([400, 1000, 1001, 2500, 4999])
    ages, pol = last_events(ev, bounds, 6, 4)
    for k, b in enumerate(bounds):
        t_last = np.full((4, 6), -1)
        p_last = np.zeros((4, 6), int)
        for e in ev[(ev["t"] >= bounds[0]) & (ev["t"] < b)]:  # time order: the last one stays
            t_last[e["y"], e["x"]], p_last[e["y"], e["x"]] = e["t"], e["p"]
        assert np.array_equal(ages[k], np.where(t_last >= 0, b - t_last, -1))
        assert np.array_equal(pol[k], p_last)
