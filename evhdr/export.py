"""Rendering a trained run and writing what a user keeps: HDR views as float32 OpenEXR, LDR
views at any exposure through the learned CRF as PNG, mu-law previews, a camera-path video, and
the CRF as CSV and a plot."""

from __future__ import annotations

import csv
import json
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import torch

from calibrate.camera import Camera
from calibrate.poses import PoseSet, load_views
from capture.errors import EvhdrError
from capture.exr import write_exr
from evhdr.config import TrainConfig
from evhdr.data import TrainData, load_dataset
from evhdr.metrics import mu_law
from evhdr.model import EvHDRModel
from evhdr.rays import image_rays, scale_intrinsics
from evhdr.train import (
    CHECKPOINT,
    as_trained,
    build_model,
    grid_resolution,
    pick_device,
    read_checkpoint,
)


@dataclass
class Run:
    """A trained run: what evaluation and export ask of it are the three methods below."""

    model: EvHDRModel
    data: TrainData
    cfg: TrainConfig
    folder: Path

    def render(self, K: torch.Tensor, c2w: torch.Tensor, width: int, height: int) -> np.ndarray:
        """HDR radiance H x W x 3 (linear, the run's own scale) seen from c2w [4, 4]."""
        return render_image(self.model, K, c2w, width, height)["radiance"]

    def ldr(self, radiance: np.ndarray, exposure_s: float) -> np.ndarray:
        """LDR H x W x 3 in [0, 1] through the learned CRF at an exposure (no blur)."""
        return ldr_at(self.model, radiance, exposure_s)

    def crf_curve(self, ln_exposure: np.ndarray) -> np.ndarray:
        """The learned CRF sampled at ln(R dt) values [K] (run's scale) -> [K, 3]."""
        x = torch.tensor(ln_exposure, dtype=torch.float32).to(self.model.aabb.device)
        return self.model.crf.curve(x).cpu().numpy()


def load_run(folder: str | Path, dataset: str | Path | None = None) -> Run:
    folder = Path(folder)
    ck = folder / CHECKPOINT
    if not ck.exists():
        raise EvhdrError(
            f"{folder}: no trained run here (no {CHECKPOINT}); train with `evhdr train` first."
        )
    state = read_checkpoint(ck)
    cfg = as_trained(TrainConfig(**state["config"]), state["config"])
    data = load_dataset(dataset or state["dataset"])
    model = build_model(cfg, data)
    res = grid_resolution(cfg, max(state["step"] - 1, 0))  # as of the last step taken
    if cfg.field == "tensorf" and res != model.field.res:
        model.field.upsample(res)
    model.load_state_dict(state["model"])
    model.grid.occupied = state["grid"]
    model.use_grid = state["use_grid"]
    device = pick_device(cfg.device)
    model = model.to(device).eval()
    model.grid.occupied = model.grid.occupied.to(device)
    return Run(model, data, cfg, folder)


def render_chunk(device: torch.device) -> int:
    """Rays per render call: on the CPU a chunk's intermediates (rays x samples x 64 floats)
    should stay near the cache: a 96 x 72 view took 0.55 s in chunks of 1024 rays against
    0.88 s in one chunk of 8192 on the 2-core machine; a GPU keeps 8192 (large launches)."""
    return 1024 if device.type == "cpu" else 8192


@torch.no_grad()
def render_image(
    model: EvHDRModel,
    K: torch.Tensor,
    c2w: torch.Tensor,
    width: int,
    height: int,
    chunk: int | None = None,
) -> dict[str, np.ndarray]:
    """Full image: radiance H x W x 3 (linear), depth H x W, rendered ``chunk`` rays at a time
    (None: ``render_chunk``'s)."""
    dev = model.aabb.device
    chunk = chunk or render_chunk(dev)
    o, d = image_rays(K, c2w, width, height)
    rad, dep = [], []
    for a in range(0, len(o), chunk):
        out = model.render_rays(o[a : a + chunk].to(dev), d[a : a + chunk].to(dev))
        rad.append(out["radiance"].cpu())
        dep.append(out["depth"].cpu())
    return {
        "radiance": torch.cat(rad).reshape(height, width, 3).numpy(),
        "depth": torch.cat(dep).reshape(height, width).numpy(),
    }


@torch.no_grad()
def ldr_at(model: EvHDRModel, radiance: np.ndarray, exposure_s: float) -> np.ndarray:
    """LDR H x W x 3 in [0, 1] of an HDR image at a given exposure (no blur: E_exp = 1)."""
    dev = model.aabb.device
    r = torch.from_numpy(radiance.reshape(-1, 3)).to(dev)
    n = r.shape[0]
    out = model.ldr(
        torch.log(r + 1e-6), torch.full((n,), exposure_s, device=dev), torch.ones(n, device=dev)
    )
    return out.reshape(radiance.shape).cpu().numpy()


def preview(radiance: np.ndarray) -> np.ndarray:
    """mu-law tone-mapped uint8 RGB preview (normalised by the image's 99.9th percentile)."""
    m = max(float(np.percentile(radiance, 99.9)), 1e-12)
    return (mu_law(np.clip(radiance / m, 0, 1)) * 255 + 0.5).astype(np.uint8)


VIEWS = ("train", "test", "path")  # the run's own views; anything else names a poses file


def view_poses(
    run: Run, views: str, n_path: int = 60
) -> tuple[list[str], torch.Tensor, Camera | None]:
    """Names, poses [V, 4, 4] and a camera (None: the run's) of the views to render: train,
    test, a smooth path, or those of a poses file (``calibrate.poses.load_views``: a
    transforms.json, whose camera is used where it has one, or a TUM file), given in the run's
    world frame, as the transforms.json that rendering writes has them."""
    data, cfg = run.data, run.cfg
    train = cfg.train_frames(data.n_frames)
    if views == "path":
        ts = data.timestamps_us[train]
        poses = PoseSet(ts, data.c2w[train].double().numpy())
        times = np.linspace(ts[0], ts[-1], n_path).astype(np.int64)
        names = [f"path_{k:04d}" for k in range(n_path)]
        return names, torch.from_numpy(poses.at(times)).float(), None
    if views in ("train", "test"):
        idx = train if views == "train" else [i for i in range(data.n_frames) if i not in train]
        if not idx:
            raise EvhdrError(
                "this run holds out no test views (holdout_every is 0); render "
                "--views train or path."
            )
        return [str(int(data.timestamps_us[i])) for i in idx], data.c2w[idx], None
    check_views(views)
    v = load_views(views)
    if v.camera is not None and v.camera.distorted:
        raise EvhdrError(
            f"{views}: its camera has lens distortion, and evhdr renders pinhole views; "
            "set k1, k2, p1 and p2 to 0 or drop the camera to render at the run's."
        )
    return v.names, torch.from_numpy(v.c2w).float(), v.camera


def check_views(views: str) -> None:
    """EvhdrError in one sentence unless ``views`` is one of VIEWS or a file."""
    if views not in VIEWS and not Path(views).is_file():
        raise EvhdrError(
            f"--views {views!r}: choose train, test or path, or give a poses file "
            "(transforms.json or TUM) that exists."
        )


def render_views(
    run: Run,
    out: str | Path,
    views: str = "train",
    exposures_s=(),
    scale: float = 1.0,
    video: bool = True,
    n_path: int = 60,
) -> dict:
    """Render and write ``views`` (see ``view_poses``) at ``scale`` of their camera's size;
    returns a summary. LDR exposures in seconds; none = the recording's median exposure. A
    camera path (path, or a poses file of two views or more) also becomes a video."""
    out = Path(out)
    data = run.data
    names, poses, camera = view_poses(run, views, n_path)
    if camera is None:
        K = scale_intrinsics(data.K, scale)
        w, h = int(round(data.width * scale)), int(round(data.height * scale))
    else:
        camera = camera.scaled(scale)
        K, w, h = torch.from_numpy(camera.K).to(data.K.dtype), camera.width, camera.height
    for sub in ("hdr", "ldr", "preview"):
        (out / sub).mkdir(parents=True, exist_ok=True)
    exps = list(exposures_s) or [float(data.exposure_s.median())]
    frames = []
    written = []
    for name, c2w in zip(names, poses, strict=True):
        img = render_image(run.model, K, c2w, w, h)
        rad = img["radiance"]
        write_exr(out / "hdr" / f"{name}.exr", rad)
        cv2.imwrite(str(out / "preview" / f"{name}.png"), preview(rad)[..., ::-1])
        for e in exps:
            ldr = (np.clip(ldr_at(run.model, rad, e), 0, 1) * 255 + 0.5).astype(np.uint8)
            cv2.imwrite(str(out / "ldr" / f"{name}_{e * 1e6:.0f}us.png"), ldr[..., ::-1])
        frames.append(preview(rad))
        written.append({"name": name, "c2w": c2w.numpy()})
    _write_transforms(out / "transforms.json", K, w, h, written)
    export_crf(run.model, out, data)
    if video and views not in ("train", "test") and len(frames) > 1:  # a camera path
        write_video(out / "path.mp4", frames)
    return {"views": len(names), "folder": str(out), "size": f"{w}x{h}"}


def _write_transforms(path: Path, K: torch.Tensor, w: int, h: int, views: list[dict]) -> None:
    flip = np.diag([1.0, -1.0, -1.0, 1.0])
    frames = []
    for v in views:
        f = {
            "file_path": f"hdr/{v['name']}.exr",
            "transform_matrix": (v["c2w"].astype(np.float64) @ flip).tolist(),
        }
        if v["name"].isdigit():
            f["timestamp_us"] = int(v["name"])
        frames.append(f)
    k = K.numpy()
    path.write_text(
        json.dumps(
            {
                "camera_model": "OPENCV",
                "fl_x": float(k[0, 0]),
                "fl_y": float(k[1, 1]),
                "cx": float(k[0, 2]),
                "cy": float(k[1, 2]),
                "w": w,
                "h": h,
                "k1": 0,
                "k2": 0,
                "p1": 0,
                "p2": 0,
                "frames": frames,
            },
            indent=1,
        )
    )


def export_crf(model: EvHDRModel, out: Path, data: TrainData) -> Path:
    """crf.csv (ln_exposure,r,g,b over the range the data covers, +-4) and crf.png."""
    lo, hi = _ln_exposure_range(model, data)
    x = torch.linspace(lo - 4, hi + 4, 241)
    y = model.crf.curve(x.to(model.aabb.device)).cpu().numpy()
    with (out / "crf.csv").open("w", newline="") as f:
        wr = csv.writer(f)
        wr.writerow(["ln_exposure", "r", "g", "b"])
        for a, row in zip(x.numpy(), y, strict=True):
            wr.writerow([f"{a:.4f}"] + [f"{v:.6f}" for v in row])
    cv2.imwrite(str(out / "crf.png"), plot_crf(x.numpy(), y, (lo, hi)))
    return out / "crf.csv"


@torch.no_grad()
def _ln_exposure_range(model: EvHDRModel, data: TrainData, n: int = 4096) -> tuple[float, float]:
    """1st-99th percentile of ln(R dt) over random training pixels: what the CRF was fit on."""
    g = torch.Generator().manual_seed(0)
    f = torch.randint(data.n_frames, (n,), generator=g)
    pix = torch.randint(data.width * data.height, (n,), generator=g)
    from evhdr.rays import pixel_rays

    dev = model.aabb.device
    o, d = pixel_rays(data.K, data.c2w[f], pix % data.width, pix // data.width)
    lr = model.render_rays(o.to(dev), d.to(dev))["log_radiance"].cpu()
    x = (lr + torch.log(data.exposure_s[f])[:, None]).flatten().numpy()
    return float(np.percentile(x, 1)), float(np.percentile(x, 99))


def plot_crf(x: np.ndarray, y: np.ndarray, covered: tuple[float, float]) -> np.ndarray:
    """A 480 x 360 BGR plot of the three response curves."""
    W, H, m = 480, 360, 40
    img = np.full((H, W, 3), 255, np.uint8)
    x0, x1 = float(x.min()), float(x.max())

    def px(a, b):
        return int(m + (a - x0) / (x1 - x0) * (W - 2 * m)), int(H - m - b * (H - 2 * m))

    a0, a1 = px(max(covered[0], x0), 0)[0], px(min(covered[1], x1), 0)[0]
    cv2.rectangle(img, (a0, m), (a1, H - m), (245, 230, 220), -1)
    cv2.rectangle(img, (m, m), (W - m, H - m), (0, 0, 0), 1)
    for c, colour in enumerate(((0, 0, 220), (0, 160, 0), (220, 0, 0))):
        pts = np.array([px(a, b) for a, b in zip(x, y[:, c], strict=True)], np.int32)
        cv2.polylines(img, [pts], False, colour, 2, cv2.LINE_AA)
    cv2.putText(
        img,
        "learned CRF: LDR vs ln exposure",
        (m, 25),
        cv2.FONT_HERSHEY_SIMPLEX,
        0.5,
        (0, 0, 0),
        1,
        cv2.LINE_AA,
    )
    cv2.putText(img, f"{x0:.1f}", (m - 10, H - 15), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (0, 0, 0), 1)
    cv2.putText(img, f"{x1:.1f}", (W - m - 20, H - 15), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (0, 0, 0), 1)
    return img


def write_video(path: Path, frames: list[np.ndarray], fps: int = 25) -> Path:
    """MP4 (H.264 through imageio-ffmpeg's bundled ffmpeg) of RGB uint8 frames."""
    import imageio.v2 as imageio

    h, w = frames[0].shape[:2]
    pad = [(0, h % 2), (0, w % 2), (0, 0)]  # H.264 needs even sizes
    with imageio.get_writer(
        str(path), fps=fps, codec="libx264", quality=8, macro_block_size=1
    ) as wr:
        for f in frames:
            wr.append_data(np.pad(f, pad, mode="edge"))
    return path
