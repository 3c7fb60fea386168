"""`savn acoustics bake`: what an env reads from a bake is what it would have traced, a bake
is made once, found only by its own settings, and an interrupted one leaves nothing behind."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
from conftest import cpu_seconds, default_sigint
from savn import bake
from savn.cli import main
from savn.envs import make_vector_env

# One small room scene, a few rays: seconds to bake.
TINY = [
    "env.scenes.kinds=[room]",
    "env.scenes.train=1",
    "env.audio.rays=40",
    "env.sensors=[audio]",
    "env.episode.num_sources=2",
]


def _walk(overrides, steps=12):
    env = make_vector_env(None, num_envs=3, overrides=overrides)
    obs, _ = env.reset(seed=7)
    rng = np.random.default_rng(0)
    audio = [obs["audio"].copy()]
    for _ in range(steps):
        obs, *_ = env.step(rng.integers(0, 4, size=3))
        audio.append(obs["audio"].copy())
    stats = env._sim.cache_stats()
    env.close()
    return np.stack(audio), stats


def test_an_env_reads_from_a_bake_exactly_what_it_would_trace(tmp_path, capsys):
    from savn.config import load_config

    d = tmp_path / "bake"
    sets = [a for o in TINY for a in ("--set", o)]
    cfg = load_config(None, [*TINY, f"env.audio.bake_dir={d}"])
    assert bake.missing(cfg) == (1, 1)  # what `savn train` warns about
    assert (
        main(
            [
                "acoustics",
                "bake",
                *sets,
                "--dir",
                str(d),
                "--json",
                str(tmp_path / "b.json"),
                "--no-progress",
            ]
        )
        == 0
    )
    out = capsys.readouterr().out
    assert "1 scenes (1 baked now)" in out, out
    report = json.loads((tmp_path / "b.json").read_text())
    (scene,) = report["scenes"]
    files = sorted(p.name for p in d.iterdir())
    assert files == [os.path.basename(scene["path"])] and files[0].endswith(".savnbake")
    assert os.path.getsize(scene["path"]) == scene["bytes"] > 0
    assert bake.missing(cfg) == (0, 1)
    assert bake.missing(load_config(None, [*TINY, "env.audio.bake_dir=null"])) == (0, 0)
    # A second call finds it and traces nothing.
    assert main(["acoustics", "bake", *sets, "--dir", str(d), "--no-progress"]) == 0
    assert "(0 baked now)" in capsys.readouterr().out

    traced, st0 = _walk([*TINY, "env.audio.bake_dir=null"])
    baked, st1 = _walk([*TINY, f"env.audio.bake_dir={d}"])
    assert st0["baked_traces"] == 0
    assert st1["baked_traces"] > 0, st1
    np.testing.assert_array_equal(traced, baked)  # bit for bit
    # Other tracer settings do not find it (their key differs) and trace instead.
    _, st2 = _walk([*TINY, "env.audio.rays=41", f"env.audio.bake_dir={d}"])
    assert st2["baked_traces"] == 0


def test_auto_bake_dir_follows_the_environment(tmp_path, monkeypatch):
    monkeypatch.setenv("SAVN_BAKE_DIR", str(tmp_path / "x"))
    assert bake.resolve_dir("auto") == tmp_path / "x"
    assert bake.resolve_env({})["audio"]["bake_dir"] == str(tmp_path / "x")
    assert bake.resolve_env({"audio": {"bake_dir": None}})["audio"]["bake_dir"] is None
    monkeypatch.delenv("SAVN_BAKE_DIR")
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "c"))
    assert bake.default_dir() == tmp_path / "c" / "savn" / "bake"


def test_bake_without_a_folder_names_the_field(capsys):
    rc = main(["acoustics", "bake", "--set", "env.audio.bake_dir=null", "--no-progress"])
    assert rc == 1
    assert "env.audio.bake_dir" in capsys.readouterr().err


def test_ctrl_c_during_a_bake_leaves_no_file(tmp_path):
    d = tmp_path / "bake"
    code = (
        "import sys; from savn.cli import main; "
        f"sys.exit(main(['acoustics', 'bake', '--set', 'env.scenes.kinds=[apartment]', "
        f"'--set', 'env.scenes.train=1', '--set', 'env.audio.rays=4000', '--dir', {str(d)!r}]))"
    )
    p = subprocess.Popen(
        [sys.executable, "-c", code],
        stderr=subprocess.PIPE,
        text=True,
        preexec_fn=default_sigint,
    )
    deadline = time.monotonic() + 300
    while not (d.exists() and any(d.iterdir())):  # the temporary file is open
        assert p.poll() is None, p.stderr.read()
        assert time.monotonic() < deadline, "the bake never started"
        time.sleep(0.05)
    # Into the bake by CPU seconds of the child, not by wall time (a loaded machine stretches
    # the latter): 0.3 CPU s after the file appeared (this was a 0.5 s sleep).
    cpu = cpu_seconds(p.pid)
    while cpu_seconds(p.pid) < cpu + 0.3:
        assert p.poll() is None, "the bake ended before the signal; make it longer"
        assert time.monotonic() < deadline, "the bake made no progress"
        time.sleep(0.02)
    p.send_signal(signal.SIGINT)
    rc = p.wait(timeout=300)
    err = p.stderr.read()
    assert rc == 130, err[-2000:]
    assert "interrupted" in err
    assert list(d.iterdir()) == [], "a partial bake was left"


def test_prune_removes_only_the_other_bakes_of_the_same_scenes(tmp_path, capsys):
    d = tmp_path / "bake"
    sets = [a for o in TINY for a in ("--set", o)]
    base = ["acoustics", "bake", *sets, "--dir", str(d), "--no-progress"]
    # A bake of other settings (what an older savn or another config leaves) and a file of
    # another scene with the same suffix.
    assert main([*base, "--set", "env.audio.rays=41"]) == 0
    (old,) = d.iterdir()
    other = d / "another-scene-00000000000000000000000000000000.savnbake"
    other.write_bytes(b"not ours")
    assert main([*base, "--prune"]) == 0
    out = capsys.readouterr().out
    assert "pruned 1 stale bakes" in out, out
    names = sorted(p.name for p in d.iterdir())
    assert old.name not in names and other.name in names and len(names) == 2
    # Nothing left to prune; the kept bake is still found.
    assert main([*base, "--prune"]) == 0
    assert "(0 baked now)" in capsys.readouterr().out
    assert sorted(p.name for p in d.iterdir()) == names
