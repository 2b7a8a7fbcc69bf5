"""`evhdr train / render / eval` on bad input: one line naming the thing and what to do."""

import json

import pytest
import torch
from typer.testing import CliRunner

from evhdr.cli import app
from evhdr.train import train
from tests.evhdr.conftest import tiny_config


def _run(*args):
    res = CliRunner().invoke(app, list(map(str, args)))
    assert res.exit_code == 1 and "Traceback" not in res.output, res.output
    line = res.output.strip()
    assert line.startswith("error:") and "\n" not in line, res.output
    return line


def test_train_on_a_missing_dataset(tmp_path):
    line = _run("train", tmp_path / "none.h5", "--out", tmp_path / "run")
    assert "none.h5" in line and "evhdr slice" in line
    assert not (tmp_path / "run").exists()


def test_train_on_a_file_that_is_not_a_dataset(tmp_path):
    bad = tmp_path / "notes.h5"
    bad.write_text("not hdf5")
    line = _run("train", bad, "--out", tmp_path / "run")
    assert "notes.h5" in line and "dataset" in line


def test_train_config_with_a_wrong_key(tiny_dataset, tmp_path):
    cfg = tmp_path / "train.yaml"
    cfg.write_text("iters: 10\nlearning_rate: 0.1\n")
    line = _run("train", tiny_dataset["path"], "--out", tmp_path / "run", "--config", cfg)
    assert "learning_rate" in line
    assert not (tmp_path / "run" / "checkpoint.pt").exists()


def test_render_without_a_run(tmp_path):
    line = _run("render", tmp_path, "--out", tmp_path / "r")
    assert "no trained run" in line and "evhdr train" in line


@pytest.mark.parametrize("views", ["novel", "all"])
def test_render_with_unknown_views(tmp_path, views):
    line = _run("render", tmp_path, "--out", tmp_path / "r", "--views", views)
    assert repr(views) in line and "train, test or path" in line


@pytest.mark.parametrize(
    "change, says",
    [
        (dict(k1=-0.2), "lens distortion"),
        (dict(scale=2.0), "not a rotation"),
    ],
)
def test_render_at_a_poses_file_it_cannot_render(full_run, tmp_path, change, says):
    _, run = full_run
    ok = CliRunner().invoke(
        app, ["render", str(run), "--out", str(tmp_path / "r"), "--scale", "0.5"]
    )
    assert ok.exit_code == 0, ok.output
    views = json.loads((tmp_path / "r" / "transforms.json").read_text())
    views["k1"] = change.get("k1", 0)
    m = views["frames"][0]["transform_matrix"]
    views["frames"][0]["transform_matrix"] = [
        [change.get("scale", 1.0) * v for v in row[:3]] + row[3:] for row in m
    ]
    (tmp_path / "v.json").write_text(json.dumps(views))
    line = _run("render", run, "--out", tmp_path / "again", "--views", tmp_path / "v.json")
    assert says in line and "v.json" in line
    assert not (tmp_path / "again").exists()


def test_eval_against_a_folder_that_is_not_ground_truth(tmp_path):
    (tmp_path / "gt").mkdir()
    line = _run("eval", tmp_path, "--gt", tmp_path / "gt")
    assert "transforms.json" in line and "ground-truth.md" in line


def test_render_a_run_of_an_older_model_format(tiny_dataset, tmp_path):
    """A checkpoint whose densities are per world unit (format 1) would render wrongly now."""
    out = tmp_path / "run"
    train(tiny_dataset["path"], out, tiny_config(iters=2, upsample_at=[]), progress=False)
    state = torch.load(out / "checkpoint.pt", weights_only=False)
    del state["model_format"]  # as format 1 wrote it
    torch.save(state, out / "checkpoint.pt")
    line = _run("render", out, "--out", tmp_path / "r")
    assert "checkpoint.pt" in line and "model format 1" in line and "train it again" in line
    assert not (tmp_path / "r").exists()
