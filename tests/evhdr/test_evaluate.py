"""`evhdr eval` against a fake run that renders the ground truth exactly: the similarity between
the run's frame and the ground truth's is recovered and every figure is perfect."""

import json
import math
from types import SimpleNamespace

import numpy as np
import torch
from scipy.spatial.transform import Rotation

from calibrate.poses import load_poses
from capture.exr import read_exr
from evhdr.config import TrainConfig
from evhdr.evaluate import (
    covered_range,
    crf_error,
    evaluate,
    saturation_point,
    to_json,
    to_markdown,
)

S, T = 2.5, np.array([1.0, -2.0, 0.5])
ROT = Rotation.from_rotvec([0.3, -0.5, 0.9]).as_matrix()


class ExactRun:
    """Poses in a frame related to the ground truth's by gt = S ROT x + T; renders, LDR views
    and CRF taken from the ground truth itself."""

    def __init__(self, gt_dir):
        tr = json.loads((gt_dir / "transforms.json").read_text())
        gt = load_poses(gt_dir / "transforms.json")
        c2w = np.array(gt.c2w, dtype=np.float64)
        run = np.tile(np.eye(4), (len(c2w), 1, 1))
        run[:, :3, :3] = ROT.T @ c2w[:, :3, :3]
        run[:, :3, 3] = ((c2w[:, :3, 3] - T) @ ROT) / S
        self.files = [gt_dir / f["file_path"] for f in tr["frames"]]
        self.table = np.loadtxt(gt_dir / "crf.csv", delimiter=",", skiprows=1)
        img = read_exr(self.files[0])
        self.data = SimpleNamespace(
            timestamps_us=torch.tensor(gt.timestamps_us),
            c2w=torch.from_numpy(run),
            n_frames=len(run),
            width=img.shape[1],
            height=img.shape[0],
            K=torch.eye(3),
            exposure_s=torch.full((len(run),), 0.01),
            depth_range=tuple(float(v) / S for v in tr["depth_range"]),
        )
        self.cfg = TrainConfig(holdout_every=2)
        self.rendered = 0

    def render(self, K, c2w, width, height):
        d = (self.data.c2w[:, :3, 3] - c2w[:3, 3].double()).norm(dim=-1)
        k = int(d.argmin())
        assert float(d[k]) < 1e-4, "evaluate asked for a pose the run does not have"
        self.rendered += 1
        return read_exr(self.files[k])

    def _crf(self, x):
        return np.stack(
            [np.interp(x[..., c], self.table[:, 0], self.table[:, 1 + c]) for c in range(3)], -1
        )

    def ldr(self, radiance, exposure_s):
        return self._crf(np.log(np.maximum(radiance, 1e-12) * exposure_s))

    def crf_curve(self, ln_exposure):
        return self._crf(np.repeat(np.asarray(ln_exposure)[:, None], 3, -1))


def test_eval_recovers_a_known_similarity_and_perfect_figures(tiny_dataset):
    run = ExactRun(tiny_dataset["gt"])
    res = evaluate(run, tiny_dataset["gt"], views="test")
    a = res["alignment"]
    print(f"recovered scale {a['scale']:.6f} (true {S}), rot err {a['rot_err_deg_max']:.2e} deg")
    assert abs(a["scale"] - S) < 1e-6 * S
    assert a["rot_err_deg_max"] < 1e-4 and a["pos_err_frac_max"] < 1e-6
    assert a["rot_err_deg_median"] <= a["rot_err_deg_max"]
    assert a["pos_err_frac_median"] <= a["pos_err_frac_max"]
    assert run.rendered == len(res["views"]) == run.data.n_frames // 2
    m = res["mean"]
    assert res["scale"] == 1.0
    assert m["hdr_psnr"] == math.inf and m["hdr_psnr_raw"] == math.inf
    assert m["hdr_ssim"] == 1.0 and m["hdr_ssim_raw"] == 1.0
    assert m["ldr_psnr"] == math.inf and m["ldr_ssim"] == 1.0
    assert len([k for k in m if k.startswith("ldr_psnr_")]) == 3  # dt/4, dt, 4 dt
    assert m["crf_rms"] < 1e-9
    # the range the CRF is scored on ends below the table's clip, which some pixels lie beyond
    sat = saturation_point(run.table)
    assert (np.array(res["crf_range_ln_exposure"])[:, 1] < sat).all()
    assert all(r["error"] == 0.0 for r in res["by_level"])
    assert all(r["log_ratio"] == 0.0 for r in res["by_level"] if r["pixels"] > 0)
    assert res["above_max"]["share"] == 0.0 and "above their view's" not in to_markdown(res)
    assert abs(res["log_contrast"] - 1.0) < 1e-9 and "Log contrast: 1.000" in to_markdown(res)
    back = json.loads(to_json(res))  # strict JSON: inf written as a string
    assert back["mean"]["hdr_psnr"] == "inf"
    assert "inf" in to_markdown(res) and "Where the error sits" in to_markdown(res)


def test_eval_sees_a_wrong_render(tiny_dataset):
    """The same fake, 10% too bright in one channel: the figures drop (the test can fail)."""
    run = ExactRun(tiny_dataset["gt"])
    exact = run.render

    def tinted(*a):
        img = exact(*a).copy()
        img[..., 0] *= 1.1
        return img

    run.render = tinted
    res = evaluate(run, tiny_dataset["gt"], views="test")
    m = res["mean"]
    assert 20 < m["hdr_psnr"] < 60 and m["ldr_psnr"] < 60
    # the red maximum rendered 1.1x: above the ground truth's maximum, which the clip hides
    assert res["above_max"]["share"] > 0 and res["above_max"]["median_ratio"] > 1.0
    assert "above their view's ground-truth maximum" in to_markdown(res)


def test_eval_renders_at_the_orientations_the_run_learned(tiny_dataset):
    """The run's camera centres off by a 1 deg turn of its path (the trade of rotation for
    translation a short baseline leaves COLMAP), its orientations exact: the ground-truth
    poses it is asked to render come back in the run's orientations. With the alignment's
    points ahead at the trajectory's extent instead of the scene's depth they came out 0.23 deg
    off, a shift of the whole image."""
    run = ExactRun(tiny_dataset["gt"])
    c = run.data.c2w[:, :3, 3].numpy()
    turn = Rotation.from_euler("z", 1.0, degrees=True).as_matrix()
    run.data.c2w[:, :3, 3] = torch.from_numpy((c - c.mean(0)) @ turn.T + c.mean(0))
    asked = []

    def render(K, c2w, width, height):
        d = (run.data.c2w[:, :3, 3] - c2w[:3, 3].double()).norm(dim=-1)
        k = int(d.argmin())
        asked.append((k, c2w[:3, :3].double().numpy()))
        return read_exr(run.files[k])

    run.render = render
    res = evaluate(run, tiny_dataset["gt"], views="test")
    assert res["alignment"]["rot_err_deg_max"] < 0.1
    assert "rotation error median" in to_markdown(res)
    errs = []
    for k, R in asked:
        rel = run.data.c2w[k, :3, :3].numpy().T @ R
        errs.append(np.degrees(np.arccos(np.clip((np.trace(rel) - 1) / 2, -1, 1))))
    print(f"rendered orientation error max {max(errs):.3f} deg")
    assert len(asked) == run.data.n_frames // 2 and max(errs) < 0.1


def test_crf_error_counts_only_the_exposures_the_views_cover():
    """The issue's CRF measure is over the exposures the data covers: a curve right there and
    wrong in the extrapolated dark tail (where a gamma-1/5 table still reads 0.02-0.1) scores 0."""
    x = np.linspace(-20, 0, 401)
    table = np.column_stack([x] + [np.exp(x / 5)] * 3)  # a gamma-1/5 response
    gts = [np.full((4, 4, 3), np.exp(-6.0)), np.full((4, 4, 3), np.exp(-2.0))]
    gts[0][0, 0] = 0.0  # a black pixel holds no exposure
    covered = covered_range(gts, [0.01, 0.01])
    assert np.allclose(covered, [[-6 + np.log(0.01), -2 + np.log(0.01)]] * 3, atol=0.1)

    class Run:
        def crf_curve(self, ln_e):
            good = (ln_e >= covered[0, 0]) & (ln_e <= covered[0, 1])
            return np.where(good, np.exp(ln_e / 5), 0.0)[:, None].repeat(3, 1)

    assert crf_error(Run(), table, 1.0, covered) < 1e-9
    assert crf_error(Run(), table, 1.0) > 0.1  # over the whole unclipped table it is wrong


def test_clipped_pixels_do_not_stretch_the_crf_range_over_what_no_pixel_reaches():
    """An under-exposed recording: most pixels in the response's toe, a lamp far beyond its
    clip, nothing between. The clipped pixels say only that they lie beyond the clip, so the
    range the CRF is scored on ends at the toe's pixels, and a curve right there and wrong in
    the unreached upper half scores 0; counting the lamp, the range spans that half."""
    x = np.linspace(-14, 0, 281)
    g = np.minimum(np.exp(0.45 * (x + 4)), 1.0)  # gamma 2.2, clipping at ln exposure -4
    table = np.column_stack([x, g, g, 0.9 * np.exp(x / 40)])  # blue never reaches the clip
    sat = saturation_point(table)
    assert np.allclose(sat[:2], -4 - np.log(0.98) / 0.45, atol=0.05) and sat[2] == np.inf
    dark = np.full((10, 10, 3), np.exp(-9.0) / 0.01)
    dark[:2] = np.exp(-1.0) / 0.01  # the lamp: 20% of the pixels, far beyond the clip
    both = covered_range([dark], [0.01])
    assert np.allclose(both[:, 1], -1.0, atol=1e-6)  # the lamp stretches the range
    below = covered_range([dark], [0.01], sat)
    assert np.allclose(below[:2], [[-9.0, -9.0]] * 2, atol=1e-6)
    assert np.allclose(below[2], [-9.0, -1.0], atol=1e-6)  # no clip: every pixel counts

    class Run:
        def crf_curve(self, ln_e):
            right = np.minimum(np.exp(0.45 * (ln_e + 4)), 1.0)
            wrong = np.minimum(np.exp(0.7 * (ln_e + 5)), 1.0)  # saturates early
            out = np.where(ln_e <= -8.5, right, wrong)[:, None].repeat(3, 1)
            out[:, 2] = 0.9 * np.exp(ln_e / 40)
            return out

    assert crf_error(Run(), table, 1.0, below) < 1e-9
    assert crf_error(Run(), table, 1.0, both) > 0.05


def test_eval_against_a_folder_that_is_not_ground_truth_says_so(tmp_path):
    from typer.testing import CliRunner

    from evhdr.cli import app

    out = tmp_path / "metrics.json"
    res = CliRunner().invoke(
        app, ["eval", str(tmp_path), "--gt", str(tmp_path), "--json", str(out)]
    )
    assert res.exit_code == 1 and "no transforms.json" in res.output, res.output
    assert "docs/ground-truth.md" in res.output and "Traceback" not in res.output
    assert not out.exists()


def test_ground_truth_at_another_resolution_is_named(tiny_dataset, tmp_path):
    """A ground-truth view whose size is not the run's: one sentence names the file and both
    sizes (before, the figures were taken on mismatched arrays)."""
    import shutil

    import pytest

    from capture.errors import EvhdrError
    from capture.exr import write_exr

    gt = tmp_path / "gt"
    shutil.copytree(tiny_dataset["gt"], gt)
    run = ExactRun(gt)
    view = run.files[1]  # a held-out view (every other frame is one)
    write_exr(view, read_exr(view)[:-2])
    with pytest.raises(EvhdrError, match=r"is \d+x\d+ but the run's frames are"):
        evaluate(run, gt, views="test")
