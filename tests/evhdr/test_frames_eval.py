"""Held-out frames against the run's prediction at their pose, exposure and blur."""

import json

import numpy as np
import torch
from typer.testing import CliRunner

from evhdr.cli import app
from evhdr.export import load_run
from evhdr.frames_eval import evaluate_frames, frame_scores, predict_frame


def test_frame_scores_count_a_clipped_match_and_only_valid_pixels():
    frame = np.full((8, 8, 3), 0.5)
    frame[:2] = 1.0  # clipped rows
    valid = np.ones((8, 8), bool)
    exact = frame_scores(frame, frame, valid)
    assert exact["frame_psnr"] == np.inf and exact["frame_ssim"] == 1.0
    assert exact["clipped_share"] == 0.25
    above = frame.copy()
    above[:2] = 0.985  # at or above the clip where the frame clipped: as good as exact
    assert frame_scores(above, frame, valid)["frame_psnr"] == np.inf
    short = frame.copy()
    short[:2] = 0.9  # below it: charged
    assert frame_scores(short, frame, valid)["frame_psnr"] < 30
    wrong = frame.copy()
    wrong[5, 5] = 0.0  # a wrong pixel that is not valid (a hot pixel) is not charged
    valid[5, 5] = False
    assert frame_scores(wrong, frame, valid)["frame_psnr"] == np.inf


def test_frames_are_predicted_at_their_own_pose_and_exposure(full_run):
    # the tiny run trains on every frame (holdout_every 0): its frames are "train" ones
    _, out = full_run
    run = load_run(out)
    res = evaluate_frames(run, "train")
    assert [v["index"] for v in res["views"]] == list(range(run.data.n_frames))
    right = res["mean"]["frame_psnr"]
    assert 15 < right < 60 and 0 < res["mean"]["frame_ssim"] <= 1
    print(f"tiny run's frames: {right:.2f} dB")
    # four times the exposure, or the pose of a frame half the recording away: the prediction
    # falls away from the frame
    run.data.exposure_s = run.data.exposure_s * 4
    assert evaluate_frames(run, "train")["mean"]["frame_psnr"] < right - 3
    run.data.exposure_s = run.data.exposure_s / 4
    c2w = run.data.c2w.clone()
    run.data.c2w = torch.roll(c2w, run.data.n_frames // 2, 0)
    assert evaluate_frames(run, "train")["mean"]["frame_psnr"] < right - 1
    run.data.c2w = c2w
    # the frame's own blur: E_exp twice as large is the CRF twice the exposure further on
    k = 5
    base = predict_frame(run, k)
    run.data.eexp[k] *= 2
    assert (predict_frame(run, k) >= base - 1e-6).all() and predict_frame(run, k).mean() > (
        base.mean() + 0.01
    )
    run.data.eexp[k] /= 2


def test_eval_without_ground_truth_scores_the_frames(full_run, tmp_path):
    _, out = full_run
    js = tmp_path / "m.json"
    res = CliRunner().invoke(app, ["eval", str(out), "--json", str(js)])
    assert res.exit_code == 1 and "Traceback" not in res.output  # it held out no frame
    assert "this run held out none (holdout_every 0); evaluate its training frames" in res.output
    assert not js.exists()
    res = CliRunner().invoke(app, ["eval", str(out), "--views", "train", "--json", str(js)])
    assert res.exit_code == 0, res.output
    m = json.loads(js.read_text())
    assert m["note"] == "no ground truth" and "mean" not in m
    psnr = m["frames"]["mean"]["frame_psnr"]
    assert f"| **mean** | | | {psnr:.3f} |" in res.output
    assert "Recorded train frames against the run's prediction" in res.output
