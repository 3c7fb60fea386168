"""Property tests (hypothesis) of the Python API under arbitrary input: every bad value raises
one of the documented exceptions (a `savn.SavnError` subclass, or FileNotFoundError), never
another exception, a panic (`pyo3_runtime.PanicException`, a BaseException) or an abort.

Examples per test: HYPOTHESIS_PROFILE=fast (default, 25) or slow (500)."""

from __future__ import annotations

import json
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


@given(field=st.sampled_from(ENV_FIELDS), value=numbers)
def test_env_config_values_raise_config_errors(field, value):
    env: dict = {}
    cur = env
    *head, last = field.split(".")
    for k in head:
        cur = cur.setdefault(k, {})
    cur[last] = value
    try:
        _sim.check_env_config(json.dumps(env))
    except DOCUMENTED:
        pass


@given(
    section=st.sampled_from(["train", "ppo", "eval", "model", "sounds", "episodes"]),
    key=st.sampled_from(["num_envs", "lr", "frames", "episodes", "split", "hidden_size", "num"]),
    value=numbers,
)
def test_python_config_values_raise_config_errors(section, key, value):
    try:
        load_config({section: {key: value}})
    except DOCUMENTED:
        pass


@pytest.fixture(scope="module")
def venv():
    env = savn.make_vector_env({"env": {"sensors": ["pose"]}}, num_envs=3)
    env.reset(seed=0)
    return env


@given(
    actions=st.one_of(
        st.lists(numbers, max_size=5),
        st.integers(),
        st.floats(),
        st.lists(st.integers(min_value=-(2**63), max_value=2**63 - 1), min_size=3, max_size=3),
    )
)
def test_actions_raise_action_errors(venv, actions):
    try:
        a = np.asarray(actions)
    except (ValueError, OverflowError):
        return
    try:
        venv.step(a)
    except DOCUMENTED:
        pass


@given(n=numbers)
def test_num_envs_raises_savn_errors(n):
    try:
        env = savn.make_vector_env({"env": {"sensors": ["pose"]}}, num_envs=n)
    except DOCUMENTED:
        return
    assert 1 <= env.num_envs <= 4096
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


@given(path=st.sampled_from(SCENE_PATHS), value=numbers)
def test_scene_json_values_raise_scene_errors(path, value):
    doc = json.loads(savn.scene.shoebox(4, 3, 2.5).to_json())
    cur = doc
    for k in path[:-1]:
        cur = cur[k]
    cur[path[-1]] = value
    try:
        savn.scene.from_json(json.dumps(doc))
    except DOCUMENTED:
        pass


@given(text=st.text(max_size=200))
def test_scene_json_text_raises_scene_errors(text):
    try:
        savn.scene.from_json(text)
    except DOCUMENTED:
        pass


@given(
    w=st.floats(allow_nan=True, allow_infinity=True),
    d=st.floats(min_value=-1, max_value=1e6),
    h=st.floats(min_value=-1, max_value=100),
)
def test_shoebox_sizes_raise_savn_errors(w, d, h):
    try:
        savn.scene.shoebox(w, d, h)
    except DOCUMENTED:
        pass


@pytest.fixture(scope="module")
def room():
    return savn.scene.shoebox(4, 3, 2.5)


@given(
    src=st.tuples(*[st.floats(allow_nan=True, allow_infinity=True, width=32)] * 3),
    rcv=st.tuples(*[st.floats(min_value=-10, max_value=10)] * 3),
    heading=st.floats(allow_nan=True, allow_infinity=True),
)
def test_rir_arguments_raise_savn_errors(room, src, rcv, heading):
    cfg = json.dumps({"rays": 0, "ism_order": 1})
    try:
        _sim.acoustics_rir(room, tuple(src), tuple(rcv), heading, config_json=cfg)
    except DOCUMENTED:
        pass


@given(x=st.floats(allow_nan=True, allow_infinity=True), y=st.floats())
def test_nearest_node_arguments(room, x, y):
    try:
        assert 0 <= room.nearest_node(x, y) < room.num_nodes
    except DOCUMENTED:
        pass
