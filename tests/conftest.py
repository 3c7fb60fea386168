import json
import os
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def default_sigint() -> None:
    """In a child before exec: SIGINT to its default, so Python installs its KeyboardInterrupt
    handler even when these tests run in a background job (where a shell starts processes with
    SIGINT ignored, and a child would inherit that)."""
    import signal

    signal.signal(signal.SIGINT, signal.SIG_DFL)


# Small, fast training settings: two single-room train scenes, cheap acoustics, 2 envs x 8
# steps (tests/test_train.py, tests/test_distributed.py, tests/test_crash_safe.py).
TINY_TRAIN = {
    "env": {
        "scenes": {"train": 2, "val": 1, "test": 1, "kinds": ["room"]},
        "episode": {"num_sources": 2},
        "sensors": ["audio"],
        "audio": {"rays": 100, "ism_order": 1},
        "vision": {"width": 48, "height": 48},
        "num_threads": 1,
    },
    "model": {"visual": []},
    "ppo": {"rollout_steps": 8, "epochs": 2, "num_minibatches": 2},
    "train": {
        "frames": 48,
        "num_envs": 2,
        "eval_every": 0,
        "checkpoint_every": 1,
        "torch_threads": 1,
        "device": "cpu",
    },
}


def tiny_train(**sections) -> dict:
    """A copy of TINY_TRAIN with some sections' fields replaced (`train={"frames": 96}`)."""
    d = json.loads(json.dumps(TINY_TRAIN))
    for sec, vals in sections.items():
        d.setdefault(sec, {}).update(vals)
    return d


@pytest.fixture
def tiny_config():
    """`tiny_train` as a fixture, for test modules that do not import conftest."""
    return tiny_train


@pytest.fixture(scope="session")
def tmp_session(tmp_path_factory):
    return tmp_path_factory.mktemp("savn")


def run_savn(args, env=None, cwd=None):
    """Runs the `savn` CLI in a subprocess; returns the CompletedProcess."""
    import subprocess

    e = dict(os.environ)
    e.update(env or {})
    return subprocess.run(
        [sys.executable, "-m", "savn.cli", *args],
        capture_output=True,
        text=True,
        env=e,
        cwd=cwd,
        timeout=600,
    )
