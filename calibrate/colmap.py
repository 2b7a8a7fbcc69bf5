"""Camera poses with COLMAP (pycolmap): frames picked evenly in time, undistorted, SIFT on
the CPU, exhaustive matching (sequential for long videos), incremental mapping with the
intrinsics held fixed; when frames do not register, all of it once more on contrast-equalised
(CLAHE) grey images, keeping the attempt that registers more. Optionally each frame is first
deblurred with its intra-exposure events. COLMAP's camera axes are OpenCV's, and its pixel
convention (centres at i + 0.5) is ours, so K passes through unchanged."""

from __future__ import annotations

import shutil
import time
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from calibrate.camera import Camera
from calibrate.poses import write_transforms
from capture.aedat4 import read_aedat4
from capture.errors import EvhdrError
from reconstruct.slicing import exposure_blur

DEBLUR_GAMMA = 2.2  # the response assumed to take a frame to linear for the deblur
DEBLUR_CLIP = (0.2, 5.0)  # bounds on the blur factor: a noise or hot pixel's events stay local
# above this frame_blur, poses say the frames look motion-blurred: the simulator's blur
# recording (30 ms, fast shaky motion) gives 0.18, its 10 ms default 0.006, gallery 0.007
BLUR_HINT = 0.05


@dataclass
class PoseResult:
    folder: Path
    requested: int
    registered: list[int]  # timestamps_us of registered frames
    missing: list[int]
    timings_s: dict[str, float] = field(default_factory=dict)
    mean_reprojection_px: float = 0.0
    features: dict[int, int] = field(default_factory=dict)
    images: str = "as recorded"  # or "CLAHE (retry)", "deblurred ...": what COLMAP's SIFT saw
    blur: float = 0.0  # frame_blur's median over the picked frames


def load_pycolmap():
    """pycolmap, imported after OpenCV. Loaded the other way round, OpenCV's next PNG write
    aborts the process ("free(): invalid pointer" inside zlib's deflateEnd, pycolmap 4.2.1 with
    the opencv 5.1 wheels: likely two bundled zlibs); every import of pycolmap goes through
    here."""
    import pycolmap

    return pycolmap


def event_deblurred(img: np.ndarray, blur: np.ndarray) -> np.ndarray:
    """A frame [H, W(, C)] uint8 brought back to its exposure start with its blur factor
    ``blur`` [H, W] (EDI: the frame records the start's radiance times the paper's Eq. 7 factor
    E, per pixel from that pixel's events inside the exposure; reconstruct.slicing.
    exposure_blur). The response is taken as gamma 2.2 to go to linear and back, E clipped to
    [0.2, 5]. A pixel's factor applies to all its channels, though its events saw only its
    Bayer channel."""
    e = np.clip(blur, *DEBLUR_CLIP)
    if img.ndim == 3:
        e = e[..., None]
    lin = (img.astype(np.float64) / 255.0) ** DEBLUR_GAMMA
    return np.clip(255.0 * (lin / e) ** (1 / DEBLUR_GAMMA) + 0.5, 0, 255).astype(np.uint8)


def frame_blur(blur: np.ndarray) -> float:
    """How far the radiance moves within one exposure, from its blur factor E [H, W] (the
    paper's Eq. 7, from the events): the mean over the pixels of |ln E| (0 for a still scene;
    0.1 is a mean change of about 10%)."""
    return float(np.mean(np.abs(np.log(np.maximum(blur, 1e-6)))))


def sharpness(img: np.ndarray) -> float:
    """Variance of the Laplacian of the grey image (higher = sharper)."""
    g = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY) if img.ndim == 3 and img.shape[2] == 3 else img
    return float(cv2.Laplacian(g, cv2.CV_64F).var())


def pick_frames(t_us: np.ndarray, images: np.ndarray, n: int, skip_blurry: bool) -> np.ndarray:
    """n frame indices evenly spread in time; with skip_blurry, each pick moves to the sharpest
    of itself and its two neighbours."""
    n = min(n, len(t_us))
    targets = np.linspace(t_us[0], t_us[-1], n)
    idx = np.unique(np.abs(t_us[None, :] - targets[:, None]).argmin(1))
    if skip_blurry:
        out = []
        for i in idx:
            cand = [j for j in (i - 1, i, i + 1) if 0 <= j < len(t_us) and j not in out]
            out.append(max(cand, key=lambda j: sharpness(images[j])))
        idx = np.array(sorted(set(out)))
    return idx


def estimate_poses(
    recording: str | Path,
    camera: Camera,
    out: str | Path,
    n_frames: int = 35,
    skip_blurry: bool = False,
    allow_drop: bool = False,
    deblur: bool = False,
    theta: float = 0.3,
) -> PoseResult:
    """``deblur``: deblur each frame with its intra-exposure events at contrast threshold
    ``theta`` (``event_deblurred``) before SIFT, so the poses are the exposure starts'; else
    the frames as recorded, whose poses (mid-exposure) are re-timed to the exposure starts,
    with a warning when they look motion-blurred (``frame_blur`` above BLUR_HINT)."""
    pycolmap = load_pycolmap()
    pycolmap.logging.minloglevel = 3  # fatal only: keep the CLI readable. Ceres warns of
    # failed solver steps it recovers from (dozens of lines on a blurred recording), and the
    # mapper's "Failed to create any sparse model" comes before our retry or our own sentence
    out = Path(out)
    tmp = out.with_name(out.name + ".partial")
    for d in (tmp, out.with_name(out.name + ".partial-first")):
        shutil.rmtree(d, ignore_errors=True)
    # events for the deblur, and for the blur check where the recording has them
    rec = read_aedat4(recording, need_frames=True, need_events=deblur)
    if (rec.width, rec.height) != (camera.width, camera.height):
        raise EvhdrError(
            f"camera is {camera.width}x{camera.height} but {recording} is "
            f"{rec.width}x{rec.height}; use the calibration of this camera."
        )
    idx = pick_frames(rec.frame_t_us, rec.frames, n_frames, skip_blurry)
    pin = camera.undistorted()
    images, exposure_of, blur = _frames_for_sfm(rec, idx, camera, deblur, theta)
    names = {f"{t}.png": t for t in exposure_of}
    if blur > BLUR_HINT and not deblur:
        print(
            f"warning: the frames look motion-blurred (their radiance moves by {blur:.2f} in "
            "log within an exposure, a median of the events' blur factor); COLMAP places "
            "blurred frames better deblurred: --deblur, or poses: {deblur: true}."
        )
    model, features, timings, contrast = _sfm_with_retry(pycolmap, tmp, images, names, pin, deblur)
    if model is None:
        raise EvhdrError(
            f"COLMAP registered no frames of {recording} (median "
            f"{int(np.median(list(features.values()) or [0]))} SIFT features per "
            "frame); try more texture, less blur, more light or more frames."
        )
    reg = _camera_poses(model, names)
    missing = sorted(set(names.values()) - set(reg))
    if missing and not allow_drop:
        raise EvhdrError(
            f"COLMAP registered {len(reg)} of {len(names)} frames; not registered "
            f"(timestamp_us): {missing[:10]}{' ...' if len(missing) > 10 else ''}"
            f". Features of those: {[features.get(t, 0) for t in missing[:10]]}. "
            "Try more texture, less blur or more frames, or allow dropping them."
        )
    ts = np.array(sorted(reg))
    c2w = np.stack([reg[t] for t in ts])
    if not deblur:  # a deblurred frame shows its exposure start already
        c2w = _at_exposure_start(ts, c2w, exposure_of)
    depth_range = _depth_range(model, reg)
    model_dir = tmp / "sparse" / "model"
    model_dir.mkdir()
    model.write(model_dir)
    err = float(model.compute_mean_reprojection_error())
    write_transforms(
        tmp / "transforms.json",
        pin,
        ts,
        c2w,
        extra={
            "depth_range": depth_range,
            "normalisation": {
                "note": "none: poses are in COLMAP's units and frame",
                "scale": 1.0,
                "centre": [0.0, 0.0, 0.0],
            },
            "colmap": {
                "registered": len(reg),
                "requested": len(names),
                "mean_reprojection_px": err,
                "timings_s": timings,
                "images": contrast,
            },
        },
        file_paths=[f"images/{t}.png" for t in ts],
    )
    if out.exists():
        shutil.rmtree(out)
    tmp.rename(out)
    return PoseResult(
        out, len(names), [int(t) for t in ts], missing, timings, err, features, contrast, blur
    )


def _frames_for_sfm(
    rec, idx: np.ndarray, camera: Camera, deblur: bool, theta: float
) -> tuple[dict[str, np.ndarray], dict[int, int], float]:
    """The picked frames ``idx`` of the recording ``rec`` as COLMAP's 8-bit images (deblurred
    by their events with ``deblur``, undistorted) -> (name -> image, exposure start
    timestamp_us -> exposure_us, the median of the frames' ``frame_blur``)."""
    images: dict[str, np.ndarray] = {}
    exposure_of: dict[int, int] = {}
    blurs: list[float] = []
    for i in idx:
        img = rec.frames[i]
        if img.shape[-1] == 1:  # a mono camera's H x W x 1: the 2-D grey image COLMAP takes
            img = img[..., 0]
        if img.dtype != np.uint8:
            img = (img / 257).astype(np.uint8)
        s, dt = int(rec.frame_t_us[i]), int(rec.frame_exposure_us[i])
        e = exposure_blur(rec.events, s, dt, rec.width, rec.height, theta)
        blurs.append(frame_blur(e))
        if deblur:
            img = event_deblurred(img, e)
        if camera.distorted:
            img = cv2.undistort(img, camera.opencv_K(), camera.dist, None, camera.opencv_K())
        images[f"{s}.png"] = img
        exposure_of[s] = dt
    return images, exposure_of, float(np.median(blurs))


def _sfm_with_retry(
    pycolmap, tmp: Path, images: dict, names: dict[str, int], pin: Camera, deblur: bool
):
    """``_sfm`` in ``tmp``; when it leaves frames unregistered, once more on CLAHE grey
    images, keeping (in ``tmp``) the attempt that registers more -> (model or None, SIFT
    features per frame by timestamp_us, timings_s, how the images were taken)."""
    model, features, timings = _sfm(pycolmap, tmp, images, names, pin)
    contrast = "deblurred by events" if deblur else "as recorded"
    if _registered(model) == len(images):
        return model, features, timings, contrast
    # Dark or flat frames: on the simulator's under-exposed recording (346 x 260, 0.6 ms,
    # median grey 24 of 255) COLMAP registered 3 of 35 frames as recorded, and all 35 on
    # contrast-limited equalised (CLAHE) grey images. Only a retry: on well-exposed
    # recordings CLAHE moved the poses' error either way (rotation median 0.16 -> 0.30 deg
    # at a quarter exposure, 0.066 -> 0.060 on gamma-1/5), so it is not the default.
    first = tmp.with_name(tmp.name + "-first")
    tmp.rename(first)
    clahe = cv2.createCLAHE(clipLimit=2.0, tileGridSize=(8, 8))
    grey = {n: clahe.apply(_grey(img)) for n, img in images.items()}
    model2, features2, timings2 = _sfm(pycolmap, tmp, grey, names, pin)
    if _registered(model2) <= _registered(model):
        shutil.rmtree(tmp)
        first.rename(tmp)
        return model, features, timings, contrast
    shutil.rmtree(first)
    contrast = f"{contrast}, CLAHE (retry)" if deblur else "CLAHE (retry)"
    return model2, features2, {**timings2, "first_attempt_s": sum(timings.values())}, contrast


def _camera_poses(model, names: dict[str, int]) -> dict[int, np.ndarray]:
    """The registered frames' camera-to-world matrices (OpenCV axes, 4 x 4) by
    timestamp_us."""
    reg = {}
    for img in model.images.values():
        if img.has_pose:
            w2c = np.eye(4)
            w2c[:3] = img.cam_from_world().matrix()
            reg[names[img.name]] = np.linalg.inv(w2c)
    return reg


def _grey(img: np.ndarray) -> np.ndarray:
    return cv2.cvtColor(img, cv2.COLOR_BGR2GRAY) if img.ndim == 3 else img


def _registered(model) -> int:
    return 0 if model is None else model.num_reg_images()


def _sfm(pycolmap, work: Path, images: dict[str, np.ndarray], names: dict[str, int], pin: Camera):
    """SIFT, matching and incremental mapping of ``images`` (name -> 8-bit image; ``names``:
    name -> timestamp_us) in the folder ``work`` -> (the model with most registered frames or
    None, SIFT features per frame by timestamp_us, timings_s)."""
    (work / "images").mkdir(parents=True)
    for name, img in images.items():
        cv2.imwrite(str(work / "images" / name), img)
    timings = {}
    db = work / "database.db"
    reader = pycolmap.ImageReaderOptions()
    reader.camera_model = "PINHOLE"
    reader.camera_params = f"{pin.fx},{pin.fy},{pin.cx},{pin.cy}"
    extraction = pycolmap.FeatureExtractionOptions()
    extraction.use_gpu = False
    # one thread: with several (extraction or matching) the poses varied from run to run, by
    # up to 0.01 in the transforms' entries; with one, two runs match bit for bit (2 s more)
    extraction.num_threads = 1
    # a DAVIS frame is 346 x 260 and often low in contrast: COLMAP's defaults are set for
    # megapixel photos; a lower DoG peak threshold keeps enough features on small frames
    extraction.sift.peak_threshold = 0.004
    t0 = time.monotonic()
    pycolmap.extract_features(
        db,
        work / "images",
        camera_mode=pycolmap.CameraMode.SINGLE,
        reader_options=reader,
        extraction_options=extraction,
        device=pycolmap.Device.cpu,
    )
    timings["extraction_s"] = time.monotonic() - t0
    t0 = time.monotonic()
    matching = pycolmap.FeatureMatchingOptions()
    matching.use_gpu = False
    matching.num_threads = 1  # one thread, as extraction: the same poses run after run
    if len(images) <= 60:
        pycolmap.match_exhaustive(db, matching_options=matching, device=pycolmap.Device.cpu)
    else:
        pycolmap.match_sequential(db, matching_options=matching, device=pycolmap.Device.cpu)
    timings["matching_s"] = time.monotonic() - t0
    features = _feature_counts(db, names)
    t0 = time.monotonic()
    opts = pycolmap.IncrementalPipelineOptions()
    opts.ba_refine_focal_length = False
    opts.ba_refine_principal_point = False
    opts.ba_refine_extra_params = False
    opts.random_seed = 0
    # the default 4 px outlier bound is for megapixel images; at 346 x 260 it keeps
    # mismatches that pull the poses (pose error max 0.80-1.02% of the extent at 4 px,
    # 0.36-0.76% at 2, over repeated runs on the default simulated recording)
    opts.mapper.filter_max_reproj_error = 2.0
    # one thread, as extraction and matching: with two, the under-exposed retry's mapping
    # (tests/calibrate/test_poses.py) came out wrong in 1 of 3 runs (median rotation error
    # 4.16 deg against 0.35); with one, 6 of 6 runs gave 0.35
    opts.num_threads = 1
    (work / "sparse").mkdir()
    models = pycolmap.incremental_mapping(db, work / "images", work / "sparse", opts)
    timings["mapping_s"] = time.monotonic() - t0
    model = max(models.values(), key=lambda r: r.num_reg_images()) if models else None
    return model, features, timings


def _at_exposure_start(starts: np.ndarray, c2w: np.ndarray, exposure_of: dict) -> np.ndarray:
    """A frame shows the scene integrated over its exposure, so COLMAP's pose is the one at
    mid-exposure; the method renders at exposure start, so re-time the poses: interpolate
    (Slerp) the mid-exposure trajectory at each exposure start (clamped at the ends)."""
    from calibrate.poses import PoseSet

    if len(starts) < 2:
        return c2w
    mids = starts + np.array([exposure_of[int(t)] // 2 for t in starts])
    out = PoseSet(mids, c2w).at(np.clip(starts, mids[0], mids[-1]))
    early = starts < mids[0]  # before the first mid-exposure: extrapolate the position
    v = (c2w[1, :3, 3] - c2w[0, :3, 3]) / (mids[1] - mids[0])
    out[early, :3, 3] = c2w[0, :3, 3] + (starts[early] - mids[0])[:, None] * v
    return out


def _feature_counts(db: Path, names: dict[str, int]) -> dict[int, int]:
    import sqlite3

    con = sqlite3.connect(db)
    try:
        rows = con.execute(
            "SELECT images.name, keypoints.rows FROM images JOIN keypoints ON "
            "images.image_id = keypoints.image_id"
        ).fetchall()
    finally:
        con.close()
    return {names[n]: int(r) for n, r in rows if n in names}


def _depth_range(model, reg: dict) -> list[float]:
    """Ray distances covering the sparse points seen by the registered cameras (1st-99th
    percentile, widened by 0.8 / 1.25)."""
    pts = np.array([p.xyz for p in model.points3D.values()])
    if len(pts) < 10:
        raise EvhdrError("COLMAP triangulated fewer than 10 points; the poses are unreliable.")
    dists = []
    for c2w in reg.values():
        d = pts - c2w[:3, 3]
        fwd = d @ c2w[:3, 2]
        dists.append(np.linalg.norm(d[fwd > 0], axis=1))
    d = np.concatenate(dists)
    return [float(0.8 * np.percentile(d, 1)), float(1.25 * np.percentile(d, 99))]
