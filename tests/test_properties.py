"""Property tests (hypothesis) of the Python API under arbitrary input: every bad value raises
one of the documented exceptions (a `savn.SavnError` subclass, or FileNotFoundError), never
another exception, a panic (`pyo3_runtime.PanicException`, a BaseException) or an abort.

Examples per test: HYPOTHESIS_PROFILE=fast (default, 25) or slow (500)."""

from __future__ import annotations

import json
import math
import os

import numpy as np
import pytest
import savn
from savn import _sim
from savn.config import load_config

hypothesis = pytest.importorskip("hypothesis")
from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

settings.register_profile(
    "fast", max_examples=25, deadline=None, suppress_health_check=list(HealthCheck)
)
settings.register_profile(
    "slow", max_examples=500, deadline=None, suppress_health_check=list(HealthCheck)
)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "fast"))

DOCUMENTED = (savn.SavnError,)

numbers = st.one_of(
    st.integers(min_value=-(2**70), max_value=2**70),
    st.floats(allow_nan=True, allow_infinity=True),
    st.booleans(),
    st.none(),
    st.text(max_size=5),
)

ENV_FIELDS = [
    "max_steps",
    "seed",
    "num_threads",
    "nav.grid_size",
    "nav.agent_radius",
    "episode.num_sources",
    "episode.min_spacing",
    "episode.source_height",
    "audio.ism_order",
    "audio.rays",
    "audio.rir_seconds",
    "audio.ear_height",
    "audio.cache_bytes",
    "vision.width",
    "vision.height",
    "vision.hfov_deg",
    "vision.max_depth",
    "scenes.train",
]


def _not_a_number(v) -> bool:
    """JSON null, text, a boolean, NaN or an infinity: never a valid numeric config value."""
    if v is None or isinstance(v, str | bool):
        return True
    return isinstance(v, float) and not math.isfinite(v)


def _raises(fn) -> bool:
    """Whether `fn()` raises a documented exception (any other exception propagates)."""
    try:
        fn()
    except DOCUMENTED:
        return True
    return False


# The episode section's metres, once checked only when an env was built (#35 found a negative
# one passing check_env_config); now checked with the rest of the config.
EPISODE_METRES = {"episode.min_spacing", "episode.source_height", "episode.min_geodesic"}


@given(field=st.sampled_from(ENV_FIELDS), value=numbers)
def test_env_config_values_raise_config_errors(field, value):
    """Every one of these fields is a count, a seed or a size in metres / pixels / degrees:
    a non-number or a negative value must raise (other values: no undocumented exception)."""
    env: dict = {}
    cur = env
    *head, last = field.split(".")
    for k in head:
        cur = cur.setdefault(k, {})
    cur[last] = value
    raised = _raises(lambda: _sim.check_env_config(json.dumps(env)))
    if _not_a_number(value) or value < 0:
        assert raised, f"env.{field} = {value!r} accepted"


@pytest.mark.parametrize("field", sorted(EPISODE_METRES))
def test_negative_episode_metres_are_rejected_by_the_config_check(field):
    """A negative episode.min_spacing / source_height / min_geodesic is named by
    `check_env_config` (which `load_config` runs), not only when an env is built."""
    key = field.split(".")[1]
    with pytest.raises(savn.ConfigError, match=field):
        _sim.check_env_config(json.dumps({"episode": {key: -1.0}}))


# Fields of the sections below, by the type of their default (the oracle's view of config.py).
INT_FIELDS = {"train.num_envs", "train.frames", "eval.episodes", "eval.num_envs",
              "model.hidden_size", "episodes.num"}  # fmt: skip
SPLIT_FIELDS = {"eval.split": ("train", "val", "test"), "sounds.split": ("heard", "unheard")}
FLOAT_FIELDS = {"ppo.lr"}


@given(
    section=st.sampled_from(["train", "ppo", "eval", "model", "sounds", "episodes"]),
    key=st.sampled_from(["num_envs", "lr", "frames", "episodes", "split", "hidden_size", "num"]),
    value=numbers,
)
def test_python_config_values_raise_config_errors(section, key, value):
    """An unknown key, a split outside its choices, a non-integer or non-positive count, a
    non-number or non-positive learning rate must raise; a small positive count, a valid
    split and a finite positive rate must not."""
    import dataclasses

    from savn.config import Config

    name = f"{section}.{key}"
    known = {f.name for f in dataclasses.fields(getattr(Config(), section))}
    raised = _raises(lambda: load_config({section: {key: value}}))
    if key not in known:
        must = True
    elif name in SPLIT_FIELDS:
        must = value not in SPLIT_FIELDS[name]
    elif name in INT_FIELDS:
        # Integral floats count as integers (`num_envs: 2.0` is 2, `2.5` an error).
        is_int = (isinstance(value, int) and not isinstance(value, bool)) or (
            isinstance(value, float) and math.isfinite(value) and value.is_integer()
        )
        must = not is_int or value < 1
        if is_int and 1 <= value <= 64:
            must = False
        elif is_int:
            return  # large counts: bounds are checked later (e.g. num_envs <= 4096 by the env)
    elif name in FLOAT_FIELDS:
        if isinstance(value, float) and math.isinf(value) and value > 0:
            return  # +inf: test_infinite_ppo_numbers_are_rejected
        must = _not_a_number(value) or value <= 0
    else:
        raise AssertionError(f"{name}: no oracle for this field; add it above")
    assert raised == must, f"{name} = {value!r}: {'accepted' if must else 'rejected'}"


@pytest.mark.parametrize(
    "key", ["ppo.lr", "ppo.adam_eps", "ppo.value_coef", "ppo.entropy_coef", "model.alpha"]
)
def test_infinite_ppo_numbers_are_rejected(key):
    """An infinite learning rate, Adam epsilon or loss coefficient is named by `load_config`
    (+inf passed its `not v > 0` / `not v >= 0` checks before #34's finite rule) instead of
    turning the first update's parameters into NaN."""
    section, field = key.split(".")
    with pytest.raises(savn.ConfigError, match=key):
        load_config({section: {field: float("inf")}})


@pytest.fixture(scope="module")
def venv():
    env = savn.make_vector_env({"env": {"sensors": ["pose"]}}, num_envs=3)
    env.reset(seed=0)
    return env


def _valid_actions(a: np.ndarray) -> bool:
    """One integral action in 0..3 per env of the 3 (integral floats count as integers)."""
    if a.shape != (3,):
        return False
    if a.dtype.kind == "f":
        if not (np.all(np.isfinite(a)) and np.all(a == np.round(a))):
            return False
    elif a.dtype.kind not in "iu":
        return False
    return bool(np.all((a >= 0) & (a <= 3)))


@given(
    actions=st.one_of(
        st.lists(numbers, max_size=5),
        st.integers(),
        st.floats(),
        st.lists(st.integers(min_value=-(2**63), max_value=2**63 - 1), min_size=3, max_size=3),
        st.lists(st.integers(min_value=0, max_value=3), min_size=3, max_size=3),
    )
)
def test_actions_raise_action_errors(venv, actions):
    """Exactly the arrays of three integral actions in 0..3 are stepped; anything else raises."""
    try:
        a = np.asarray(actions)
    except (ValueError, OverflowError):
        return
    raised = _raises(lambda: venv.step(a))
    assert raised != _valid_actions(a), f"actions {actions!r}: raised {raised}"


@given(n=numbers)
def test_num_envs_raises_savn_errors(n):
    """An integer (or integral float, not a bool) in 1..4096 makes a batch of that many envs;
    anything else raises."""
    valid = (
        not isinstance(n, bool | str | type(None))
        and math.isfinite(n)
        and float(n).is_integer()
        and 1 <= n <= 4096
    )
    try:
        env = savn.make_vector_env({"env": {"sensors": ["pose"]}}, num_envs=n)
    except DOCUMENTED:
        assert not valid, f"num_envs = {n!r} rejected"
        return
    assert valid, f"num_envs = {n!r} accepted"
    assert env.num_envs == int(n)
    env.close()


SCENE_PATHS = [
    ("ceiling_height",),
    ("walls", 0, "a", 0),
    ("walls", 0, "height"),
    ("walls", 1, "material"),
    ("rooms", 0, "max", 0),
    ("rooms", 0, "min", 1),
    ("rooms", 0, "kind"),
    ("materials", 0, "name"),
    ("materials", 0, "absorption", 0),
    ("version",),
    ("id",),
]
TEXT_PATHS = {"material", "kind", "name", "id"}


@given(path=st.sampled_from(SCENE_PATHS), value=numbers)
def test_scene_json_values_raise_scene_errors(path, value):
    """A non-number (or non-finite number) where the scene format has a number, a non-string
    where it has a name, any version but 1: raises."""
    doc = json.loads(savn.scene.shoebox(4, 3, 2.5).to_json())
    cur = doc
    for k in path[:-1]:
        cur = cur[k]
    cur[path[-1]] = value
    raised = _raises(lambda: savn.scene.from_json(json.dumps(doc)))
    if path[-1] in TEXT_PATHS:
        must = not isinstance(value, str)
    elif path == ("version",):
        must = not (isinstance(value, int) and not isinstance(value, bool) and value == 1)
    else:
        must = _not_a_number(value)
    if must:
        assert raised, f"scene {path} = {value!r} accepted"


@given(text=st.text(max_size=200))
def test_scene_json_text_raises_scene_errors(text):
    """No text of 200 characters is a scene (a scene's JSON is longer): always an error."""
    assert _raises(lambda: savn.scene.from_json(text))


@given(
    w=st.floats(allow_nan=True, allow_infinity=True),
    d=st.floats(min_value=-1, max_value=1e6),
    h=st.floats(min_value=-1, max_value=100),
)
def test_shoebox_sizes_raise_savn_errors(w, d, h):
    """A non-finite or non-positive size raises (a positive one may still be too small or
    too large: no other exception then)."""
    raised = _raises(lambda: savn.scene.shoebox(w, d, h))
    if not math.isfinite(w) or min(w, d, h) <= 0:
        assert raised, (w, d, h)


@pytest.fixture(scope="module")
def room():
    return savn.scene.shoebox(4, 3, 2.5)


@given(
    src=st.tuples(*[st.floats(allow_nan=True, allow_infinity=True, width=32)] * 3),
    rcv=st.tuples(*[st.floats(min_value=-10, max_value=10)] * 3),
    heading=st.floats(allow_nan=True, allow_infinity=True),
)
def test_rir_arguments_raise_savn_errors(room, src, rcv, heading):
    """A non-finite source coordinate or heading raises."""
    cfg = json.dumps({"rays": 0, "ism_order": 1})
    raised = _raises(
        lambda: _sim.acoustics_rir(room, tuple(src), tuple(rcv), heading, config_json=cfg)
    )
    if not all(math.isfinite(v) for v in (*src, heading)):
        assert raised, (src, heading)


@given(x=st.floats(allow_nan=True, allow_infinity=True), y=st.floats())
def test_nearest_node_arguments(room, x, y):
    """Finite coordinates give a node of the graph; a non-finite one raises."""
    if math.isfinite(x) and math.isfinite(y):
        assert 0 <= room.nearest_node(x, y) < room.num_nodes
    else:
        assert _raises(lambda: room.nearest_node(x, y)), (x, y)
