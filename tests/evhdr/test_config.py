"""Training settings: bad values are refused with one sentence naming the setting."""

import pytest

from capture.errors import EvhdrError
from evhdr.config import load_train_config


def test_an_out_of_range_setting_is_named(tmp_path):
    bad = tmp_path / "train.yaml"
    bad.write_text("event_share: 1.5\n")
    with pytest.raises(
        EvhdrError, match=r"^training setting event_share: .*less than or equal to 1"
    ):
        load_train_config(bad)


def test_a_misspelt_setting_is_named_with_the_nearest_one(tmp_path):
    bad = tmp_path / "train.yaml"
    bad.write_text("iter: 5\n")
    with pytest.raises(EvhdrError) as exc:
        load_train_config(bad)
    assert str(exc.value) == "training setting iter: no such setting; the nearest is iters."


def test_a_missing_or_malformed_config_says_so(tmp_path):
    with pytest.raises(EvhdrError, match="no such training config"):
        load_train_config(tmp_path / "absent.yaml")
    listed = tmp_path / "list.yaml"
    listed.write_text("- 1\n- 2\n")
    with pytest.raises(EvhdrError, match="a mapping of settings"):
        load_train_config(listed)


def test_overrides_are_checked_too():
    with pytest.raises(EvhdrError, match="training setting event_share"):
        load_train_config(None, event_share=-0.1)
    assert load_train_config(None, event_share=0.25).event_share == 0.25


@pytest.mark.parametrize("key", ["dist_full_level", "event_full_level"])
@pytest.mark.parametrize("value", [0.0, 1.5])
def test_a_full_level_outside_0_1_is_refused(key, value):
    # both level rules divide by it (train.level_factor: level / full_level), and an LDR level
    # above 1 could never be reached
    with pytest.raises(EvhdrError, match=rf"^training setting {key}: "):
        load_train_config(None, **{key: value})
    assert getattr(load_train_config(None, **{key: 0.3}), key) == 0.3


def test_unbiased_draws_need_some_uniform_draws():
    # draw_weights divides by 1 - event_share where a sample has no event
    with pytest.raises(
        EvhdrError, match=r"^training setting event_share_unbiased: needs event_share below 1"
    ):
        load_train_config(None, event_share=1.0, event_share_unbiased=True)
    assert load_train_config(None, event_share=0.5, event_share_unbiased=True).event_share_unbiased


def test_the_polarity_offset_refuses_the_other_readings_of_the_count():
    for other in ("event_anchor", "event_expected", "event_reading_learned"):
        with pytest.raises(EvhdrError, match=r"^training setting event_polarity_offset: .*one of"):
            load_train_config(None, event_polarity_offset=0.25, **{other: True})
        assert load_train_config(None, event_polarity_offset=0.0, **{other: True})
    with pytest.raises(EvhdrError, match="event_polarity_offset"):
        load_train_config(None, event_polarity_offset=0.6)


def test_the_learned_reading_refuses_the_fixed_one():
    with pytest.raises(EvhdrError, match=r"^training setting event_reading_learned: .*one of"):
        load_train_config(None, event_expected=True, event_reading_learned=True)
    assert load_train_config(None, event_reading_learned=True).event_reading_learned


def test_the_linear_response_refuses_the_read_noise_model_it_has_not():
    with pytest.raises(EvhdrError, match=r"^training setting crf_model: .*frame_read_noise false"):
        load_train_config(None, frame_read_noise=True, crf_model="linear")
    assert load_train_config(None, crf_model="linear").crf_model == "linear"
    assert load_train_config(None, frame_read_noise=True).crf_model == "learned"


def test_the_learned_reading_is_the_default_and_another_reading_turns_it_off():
    cfg = load_train_config(None)
    assert cfg.event_reading_learned and cfg.event_reading_start_slope == 0.95
    for other in (
        {"event_expected": True},
        {"event_anchor": True},
        {"event_polarity_offset": 0.25},
    ):
        assert not load_train_config(None, **other).event_reading_learned, other
    assert load_train_config(None, event_polarity_offset=0.0).event_reading_learned
    assert not load_train_config(None, event_reading_learned=False).event_reading_learned
    with pytest.raises(
        EvhdrError, match=r"^training setting event_reading_start_slope: .*less than"
    ):
        load_train_config(None, event_reading_start_slope=1.0)


def test_a_non_number_polarity_offset_is_named_by_its_own_field(tmp_path):
    # the default's precedence rule reads the offset before the fields are checked; a value that
    # is not a number must still end in the field's own sentence, not in the rule's float()
    bad = tmp_path / "train.yaml"
    bad.write_text("event_polarity_offset: a quarter\n")
    with pytest.raises(
        EvhdrError, match=r"^training setting event_polarity_offset: .*valid number"
    ):
        load_train_config(bad)
    with pytest.raises(EvhdrError, match=r"^training setting event_polarity_offset: "):
        load_train_config(None, event_polarity_offset=[0.25])


def test_a_negative_crf_shape_weight_is_named():
    with pytest.raises(EvhdrError, match=r"^training setting w_crf_shape: .*greater than or equal"):
        load_train_config(None, w_crf_shape=-1.0)


def test_a_non_boolean_read_noise_setting_is_named():
    with pytest.raises(EvhdrError, match=r"^training setting frame_read_noise: .*valid boolean"):
        load_train_config(None, frame_read_noise="maybe")


def test_a_schedule_longer_than_the_run_is_named():
    # the default schedule (L_e in over steps 300-600, grid grown until 600) in a 600-step run
    note = load_train_config(None, iters=600).schedule_warning()
    assert note is not None and note.startswith("the training schedule outlasts the run's 600")
    for part in ("L_e reaches its full weight at step 600", "grid grows until step 600"):
        assert part in note
    assert "empty space is skipped from step 600" in note
    assert load_train_config(None).schedule_warning() is None  # 2000 steps
    short = load_train_config(
        None, iters=600, event_warmup=(90, 180), upsample_at=[45, 90, 135, 180], occupancy_every=60
    )
    assert short.schedule_warning() is None
    # only what the run uses is named
    frames = load_train_config(None, iters=600, w_event=0.0, occupancy_res=0)
    assert frames.schedule_warning() is not None and "L_e" not in frames.schedule_warning()
    bare = load_train_config(None, iters=600, w_event=0.0, upsample_at=[], occupancy_res=0)
    assert bare.schedule_warning() is None
