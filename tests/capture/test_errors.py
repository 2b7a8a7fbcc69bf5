import pytest
from pydantic import ValidationError

from capture.errors import first_validation_error
from evhdr.config import TrainConfig
from evhdr.pipeline_config import PipelineConfig


def _message(model, data: dict, named: bool = True) -> str:
    with pytest.raises(ValidationError) as exc:
        model(**data)
    return first_validation_error(exc.value, model if named else None)


def test_a_misspelt_setting_is_named_with_the_nearest_one():
    assert _message(TrainConfig, {"iter": 3}) == "iter: no such setting; the nearest is iters"


def test_a_misspelt_nested_setting_is_looked_up_in_its_own_stage():
    # source.sim is a SimConfig inside SourceConfig: the lookup goes down both
    msg = _message(PipelineConfig, {"name": "x", "source": {"sim": {"widht": 3}}})
    assert msg == "source.sim.widht: no such setting; the nearest is width"


def test_a_key_like_no_setting_names_where_the_settings_are_listed():
    msg = _message(PipelineConfig, {"name": "x", "train": {"zzzz": 1}})
    assert (
        msg
        == "train.zzzz: no such setting; TrainConfig in evhdr/config.py lists and documents them"
    )


def test_without_the_model_pydantics_sentence_stays():
    assert _message(TrainConfig, {"iter": 3}, named=False) == "iter: Extra inputs are not permitted"
