"""Camera response functions of the simulated sensor.

An LDR value is f(x) with x the normalised exposure: x = gain * wb[c] * R * dt / X_WHITE
(R linear radiance, dt exposure in seconds); f maps [0, 1] to [0, 1] and clips above 1."""

from __future__ import annotations

import numpy as np

X_WHITE = 0.004  # radiance * seconds that saturates a channel at gain 1
WHITE_BALANCE = (1.0, 0.92, 1.1)  # per-channel (R, G, B) sensitivity
MONO_BALANCE = (1.0, 1.0, 1.0)  # a mono sensor: one sensitivity (its grey radiance in R, G, B)
CRFS = ("gamma2.2", "gamma5", "smooth", "linear")


def normalised_exposure(
    radiance: np.ndarray, dt_s: float, gain: float, wb: tuple = WHITE_BALANCE
) -> np.ndarray:
    """Linear radiance H x W x 3 (R, G, B last) over dt_s seconds -> the normalised exposure x
    of the module docstring, before noise (1 saturates a channel)."""
    return gain * np.asarray(wb, np.float32) * radiance * dt_s / X_WHITE


def apply_crf(name: str, x: np.ndarray) -> np.ndarray:
    """Normalised exposure (>= 0) -> LDR value in [0, 1]."""
    x = np.clip(x, 0.0, 1.0)
    if name == "gamma2.2":
        return x ** (1 / 2.2)
    if name == "gamma5":
        return x ** (1 / 5)
    if name == "linear":  # a raw linear read-out (a DAVIS's APS)
        return x
    if name == "smooth":  # a smooth non-gamma curve: an S-shaped film-like response
        a = 3.5
        y = (1 - np.exp(-a * x)) / (1 - np.exp(-a))
        return 0.85 * y + 0.15 * (3 * x**2 - 2 * x**3)
    raise ValueError(f"unknown CRF {name!r}; choose one of {CRFS}")


def crf_table(
    name: str, gain: float, ln_exposure: np.ndarray, wb: tuple = WHITE_BALANCE
) -> np.ndarray:
    """[N, 3] LDR values per channel for ln(R * dt) values (dt in seconds)."""
    e = np.exp(ln_exposure)[:, None]
    return apply_crf(name, gain * np.asarray(wb)[None, :] * e / X_WHITE)
