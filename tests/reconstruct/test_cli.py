"""`evhdr slice` on bad input: one line naming the thing and what to do, no traceback."""

import pytest
from typer.testing import CliRunner

from evhdr.cli import app


def _slice(*args):
    res = CliRunner().invoke(app, ["slice", *map(str, args)])
    return res.exit_code, res.output


@pytest.fixture(scope="module")
def rec(tiny_sim_path):
    return tiny_sim_path, tiny_sim_path.parent / "tiny_gt" / "transforms.json"


def _check(code, out, *phrases):
    assert code == 1 and "Traceback" not in out, out
    line = out.strip()
    assert line.startswith("error:") and "\n" not in line, out
    for p in phrases:
        assert p in line, out


def test_tum_file_with_wrong_columns(rec, tmp_path):
    path, _ = rec
    tum = tmp_path / "poses.txt"
    tum.write_text("0.0 1 2 3 0 0 0\n0.1 1 2 3 0 0 0\n")  # 7 columns: qw missing
    _check(*_slice(path, "--poses", tum, "--out", tmp_path / "d.h5"), "8 columns", "has 7")
    assert not (tmp_path / "d.h5").exists()


def test_missing_camera_file(rec, tmp_path):
    path, poses = rec
    code, out = _slice(
        path, "--poses", poses, "--camera", tmp_path / "nope.json", "--out", tmp_path / "d.h5"
    )
    _check(code, out, "nope.json", "no such camera file")


def test_unknown_noise_filter_names_the_setting(rec, tmp_path):
    path, poses = rec
    code, out = _slice(path, "--poses", poses, "--noise-filter", "median", "--out", tmp_path / "d")
    _check(code, out, "noise_filter", "refractory")


def test_unparsable_pair_steps(rec, tmp_path):
    path, poses = rec
    code, out = _slice(path, "--poses", poses, "--pair-steps", "1,two", "--out", tmp_path / "d")
    _check(code, out, "--pair-steps", "1,2")


def test_an_off_on_ratio_out_of_range_names_the_setting(rec, tmp_path):
    path, poses = rec
    code, out = _slice(path, "--poses", poses, "--theta-off-ratio", "0", "--out", tmp_path / "d")
    _check(code, out, "theta_off_ratio", "greater than or equal to 0.25")
    assert not (tmp_path / "d").exists()
