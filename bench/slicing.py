"""Slicing benchmark: events/s for slicing + accumulation (+ E_exp) on >= 20 M events,
against a plain per-event Python loop (on a subset) and dv_processing.EventStore.sliceTime.

    .venv/bin/python bench/slicing.py [--events 20000000] [--repeats 3]

Ends with: RESULT slicing_mev_s=... with_eexp_mev_s=... loop_mev_s=... dv_slice_mev_s=...
peak_over_raw=..."""

from __future__ import annotations

import argparse
import time
import tracemalloc

import numpy as np

from capture.aedat4 import to_event_store
from capture.recording import EVENT_DTYPE
from reconstruct.slicing import consecutive_counts, exposure_blur

W, H = 346, 260


def make_events(n: int, duration_us: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    ev = np.zeros(n, EVENT_DTYPE)
    ev["t"] = np.sort(rng.integers(0, duration_us, n))
    ev["x"] = rng.integers(0, W, n)
    ev["y"] = rng.integers(0, H, n)
    ev["p"] = rng.choice(np.array([-1, 1], np.int8), n)
    return ev


def python_loop(ev: np.ndarray, bounds: np.ndarray) -> np.ndarray:
    out = np.zeros((len(bounds) - 1, H, W), np.int32)
    k = 0
    for t, x, y, p in zip(
        ev["t"].tolist(), ev["x"].tolist(), ev["y"].tolist(), ev["p"].tolist(), strict=True
    ):
        while k < len(bounds) - 1 and t >= bounds[k + 1]:
            k += 1
        if bounds[0] <= t < bounds[-1]:
            out[k, y, x] += p
    return out


def dv_slice(ev: np.ndarray, bounds: np.ndarray) -> float:
    store = to_event_store(ev)
    t0 = time.perf_counter()
    for a, b in zip(bounds[:-1], bounds[1:], strict=True):
        s = store.sliceTime(int(a), int(b))
        arr = s.numpy()
        np.add.at(
            np.zeros((H, W), np.int32), (arr["y"], arr["x"]), np.where(arr["polarity"] > 0, 1, -1)
        )
    return time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--events", type=int, default=20_000_000)
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    duration = 6_000_000
    ev = make_events(args.events, duration)
    bounds = np.linspace(0, duration, 36).astype(np.int64)  # 35 frames, 34 intervals
    exposure = 10_000

    times, times_e = [], []
    for _ in range(args.repeats):
        t0 = time.perf_counter()
        consecutive_counts(ev, bounds, W, H)
        t1 = time.perf_counter()
        for s in bounds[:-1]:
            exposure_blur(ev, int(s), exposure, W, H, 0.3)
        t2 = time.perf_counter()
        times.append(t1 - t0)
        times_e.append(t2 - t0)
    slicing = len(ev) / np.median(times) / 1e6
    with_e = len(ev) / np.median(times_e) / 1e6

    tracemalloc.start()
    consecutive_counts(ev, bounds, W, H)
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    peak_over_raw = peak / ev.nbytes

    sub = ev[:300_000]
    sub_bounds = np.linspace(0, int(sub["t"][-1]) + 1, 36).astype(np.int64)
    t0 = time.perf_counter()
    loop_out = python_loop(sub, sub_bounds)
    loop = len(sub) / (time.perf_counter() - t0) / 1e6
    assert np.array_equal(loop_out, consecutive_counts(sub, sub_bounds, W, H))

    dv_sub = ev[:2_000_000]
    dv_bounds = np.linspace(0, int(dv_sub["t"][-1]) + 1, 36).astype(np.int64)
    dv_rate = len(dv_sub) / dv_slice(dv_sub, dv_bounds) / 1e6

    print(
        f"events: {len(ev)} ({ev.nbytes / 2**20:.0f} MiB raw), {args.repeats} repeats, "
        f"median times: slicing+accumulation {np.median(times):.3f} s, "
        f"+E_exp for 35 frames {np.median(times_e):.3f} s"
    )
    print(
        f"python loop on {len(sub)} events: {loop:.3f} Mev/s; dv sliceTime + numpy "
        f"accumulation on {len(dv_sub)} events: {dv_rate:.2f} Mev/s"
    )
    print(
        f"RESULT slicing_mev_s={slicing:.1f} with_eexp_mev_s={with_e:.1f} "
        f"loop_mev_s={loop:.3f} dv_slice_mev_s={dv_rate:.2f} peak_over_raw={peak_over_raw:.2f}"
    )


if __name__ == "__main__":
    main()
