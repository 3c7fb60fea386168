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


def cpu_seconds(pid: int) -> float:
    """User + system CPU time of a live process, from /proc (Linux): a measure of how far a
    child got that does not depend on how busy the machine is (wall time does)."""
    with open(f"/proc/{pid}/stat") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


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


@pytest.fixture(autouse=True)
def _restore_torch_threads():
    """`Trainer` sets torch's process-global intra-op thread count (train.torch_threads, or
    the measured best); every test gets the count back that it started with, so no test's
    result depends on which tests ran before it in the process."""
    torch = sys.modules.get("torch")
    n = torch.get_num_threads() if torch is not None else None
    yield
    torch = sys.modules.get("torch")
    if torch is not None:
        # Not imported before the test: torch's default is the cores of this process.
        torch.set_num_threads(n if n is not None else max(1, len(os.sched_getaffinity(0))))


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
