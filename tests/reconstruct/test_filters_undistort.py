import h5py
import numpy as np

from capture.recording import EVENT_DTYPE
from capture.sim.config import SimConfig
from capture.sim.record import record_simulation
from reconstruct.dataset import build_dataset
from reconstruct.filters import refractory_filter


def test_refractory_filter_per_pixel():
    ev = np.zeros(5, EVENT_DTYPE)
    ev["t"] = [0, 50, 60, 200, 210]
    ev["x"] = [0, 0, 1, 0, 1]
    ev["p"] = 1
    kept = refractory_filter(ev, 2, 100)
    assert kept["t"].tolist() == [0, 60, 200, 210]  # 50 follows 0 too soon; 210 is 150 after 60


def test_refractory_filter_window_runs_from_the_previous_event_kept_or_not():
    # dv-processing's rule: every event refreshes the pixel's time, so a pixel firing every
    # 60 us under a 100 us period keeps its first event only (a window from the last kept
    # event would also keep 120)
    ev = np.zeros(4, EVENT_DTYPE)
    ev["t"] = [0, 60, 120, 180]
    ev["p"] = 1
    assert refractory_filter(ev, 1, 100)["t"].tolist() == [0]


def test_simulated_hot_pixels_are_masked_and_nothing_else(tmp_path):
    """End to end on a simulated recording: the dataset's ``pixels/valid`` is False exactly at
    the simulator's hot pixels (singles and adjacent pairs), and the scene's edges stay. (On 22
    such 64 x 48 recordings, 0.5-1 s, three scenes, no hot pixel was missed and 0-2 scene pixels
    were masked besides; none on this one.)"""
    cfg = SimConfig(width=64, height=48, duration_s=1.0, seed=7, hot_pixel_sites=6)
    sim, gt = record_simulation(cfg, tmp_path / "h.aedat4")
    xy = sim.hot_pixels
    assert len(xy) > 6  # at least one site is a pair
    build_dataset(tmp_path / "h.aedat4", gt / "transforms.json", tmp_path / "h.h5")
    with h5py.File(tmp_path / "h.h5") as f:
        valid = f["pixels/valid"][:]
    expected = np.ones_like(valid)
    expected[xy[:, 1], xy[:, 0]] = False
    assert np.array_equal(valid, expected)


def test_undistortion_matches_a_pinhole_rendering(tmp_path):
    base = dict(
        width=80,
        height=60,
        duration_s=0.2,
        seed=2,
        read_noise=0.0,
        full_well=1e9,
        noise_rate_hz=0.0,
        mosaic_frames=False,
    )
    dist_cfg = SimConfig(**base, distortion=(-0.25, 0.05, 0.0, 0.0))
    _, gt = record_simulation(dist_cfg, tmp_path / "d.aedat4")
    build_dataset(tmp_path / "d.aedat4", gt / "transforms.json", tmp_path / "d.h5")
    pin, _ = record_simulation(SimConfig(**base), tmp_path / "p.aedat4")
    with h5py.File(tmp_path / "d.h5") as f:
        und = f["frames/rgb"][0].astype(float)
        valid = f["pixels/valid"][:]
        K = f["intrinsics/K"][:]
        ages, counts = f["inter/event_age_us"][:], f["inter/counts"][0]
        total = f["inter/event_total"][0]
        pol = f["inter/last_polarity"][:]
        j = f["inter/pairs"][0, 1]
    # the ages are resampled with the counts: a pixel with events has fired, the rest stays int
    assert ages.dtype == np.int32 and np.all(ages[j][counts != 0] >= 0)
    assert pol.dtype == np.int8 and np.array_equal(pol != 0, ages >= 0)  # resampled alike
    # resampled alike: each pixel's ON and OFF counts, (total +- count) / 2, stay whole
    assert np.all(total >= np.abs(counts)) and np.all((total - counts) % 2 == 0)
    ref = pin.recording.frames[0][..., ::-1].astype(float)
    inner = valid.copy()
    inner[:4], inner[-4:], inner[:, :4], inner[:, -4:] = False, False, False, False
    import cv2

    def smooth(img):  # point-sampled renders alias; compare their low-passed content
        return cv2.GaussianBlur(img, (0, 0), 1.5)

    und, ref = smooth(und), smooth(ref)
    err = np.abs(und - ref)[inner].mean()
    distorted = record_simulation(dist_cfg, tmp_path / "d2.aedat4")[0].recording.frames[0]
    dist_raw = np.abs(smooth(distorted[..., ::-1].astype(float)) - ref)[inner].mean()
    print(f"undistorted vs pinhole: mean abs {err:.2f} DN (distorted vs pinhole {dist_raw:.2f})")
    assert err < 0.4 * dist_raw
    assert not valid.all() and np.allclose(K, pin.camera.K)
