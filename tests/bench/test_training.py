"""The training benchmark's speedup: times read off the probe curves, both readings."""

from __future__ import annotations

import math

from tests.bench import load

training = load("training")

# (training time s, PSNR dB): the slow field's probes scatter, so its best is above its final
SLOW = [(0.0, 12.0), (1000.0, 18.9), (2000.0, 18.0), (3000.0, 19.9), (3600.0, 18.9)]
FAST = [(0.0, 12.0), (20.0, 18.0), (30.0, 21.0), (60.0, 25.0)]


def test_speedup_is_the_first_crossing_of_each_curve():
    assert training.time_to(SLOW, 19.9) == 3000.0
    assert training.speedup(SLOW, FAST, 19.9) == 100.0  # 3000 s against 30 s
    # to the slow field's final 18.9 dB: its first probe at or above is at 1000 s, not 3600 s
    assert training.speedup(SLOW, FAST, 18.9) == 1000.0 / 30.0


def test_a_target_never_reached_gives_nan_not_a_ratio():
    assert math.isnan(training.speedup(SLOW, FAST, 26.0))
    assert math.isnan(training.speedup(SLOW, FAST[:2], 19.9))
