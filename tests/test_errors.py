"""savn's exceptions: created under the `savn` module, so they print and pickle by that name
(torchrun workers and multiprocessing send them back to the parent) and `except ValueError`
catches every input error."""

import pickle
import traceback

import numpy as np
import pytest
import savn

INPUT_ERRORS = [
    savn.SavnError,
    savn.SceneError,
    savn.InfeasibleError,
    savn.ConfigError,
    savn.DatasetError,
    savn.ActionError,
    savn.AudioError,
    savn.VisionError,
]


@pytest.mark.parametrize("cls", INPUT_ERRORS)
def test_input_errors_live_in_savn_and_are_value_errors(cls):
    assert cls.__module__ == "savn"
    assert issubclass(cls, savn.SavnError) and issubclass(cls, ValueError)
    e = pickle.loads(pickle.dumps(cls("config `x`: bad")))
    assert type(e) is cls and str(e) == "config `x`: bad"


def test_internal_errors_are_not_input_errors():
    assert savn.InternalError.__module__ == "savn"
    assert not issubclass(savn.InternalError, ValueError)
    assert issubclass(savn.InternalError, RuntimeError)


def test_a_core_error_prints_and_pickles_as_savn_config_error():
    with pytest.raises(savn.ConfigError) as info:
        savn.make_vector_env({"env": {"max_steps": 0}}, num_envs=1)
    line = traceback.format_exception_only(info.value)[-1]
    assert line.startswith("savn.ConfigError: config `max_steps`")
    back = pickle.loads(pickle.dumps(info.value))
    assert type(back) is savn.ConfigError and str(back) == str(info.value)


def test_core_errors_map_to_their_class():
    env = savn.make_vector_env({"env": {"sensors": ["pose"]}}, num_envs=2)
    env.reset(seed=0)
    with pytest.raises(savn.ActionError, match="got 7 at env 1"):
        env.step(np.array([0, 7]))
    with pytest.raises(savn.SavnError, match="env"):
        env.episode(5)
    with pytest.raises(savn.SavnError, match="heading"):
        savn.scene.shoebox(4, 3, 2.5).optimal_actions(0, 9, 1)
    with pytest.raises(savn.AudioError, match="sample_rate"):
        savn.acoustics.mix(
            savn.scene.shoebox(4, 3, 2.5),
            [[1.0, 1.0, 1.2]],
            np.zeros((1, 16000), np.float32),
            (2.0, 2.0, 1.2),
            sample_rate=44100,
        )
    with pytest.raises(FileNotFoundError):
        savn.episodes.load("no-such-dataset.json.gz")
