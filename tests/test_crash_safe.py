"""Crash-safe runs (#14, item 4) and preemption (#13) in one process: a training subprocess
SIGKILLed at several moments resumes each time from its last good checkpoint and ends where an
uninterrupted run ends; a corrupt or missing latest checkpoint is named and the previous one
used; logs never repeat an update; SIGTERM / SIGUSR1 save at the update boundary."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import pytest
import torch
import yaml
from conftest import ROOT, cpu_seconds, tiny_train
from savn.config import load_config
from savn.rl.checkpoint import load_checkpoint

FRAMES_PER_UPDATE = 8 * 2  # rollout steps x envs


def lines(path) -> int:
    return path.read_text().count("\n") if path.exists() else 0


def test_sigkill_at_several_moments_then_resume_ends_like_an_uninterrupted_run(tmp_path):

    updates = 16
    cfg = tiny_train(train={"frames": FRAMES_PER_UPDATE * updates})
    (tmp_path / "tiny.yaml").write_text(yaml.safe_dump(cfg))
    run = tmp_path / "run"
    base = [sys.executable, "-m", "savn", "train", "--config", str(tmp_path / "tiny.yaml")]
    base += ["--run-dir", str(run), "--no-progress"]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    metrics = run / "metrics.jsonl"
    # Kill once update k is logged, plus `extra` CPU seconds of the child: at once, and a
    # fraction of an update further (inside the next rollout or checkpoint). CPU seconds, not
    # a wall-clock sleep, so the moments do not move with the machine's load.
    for i, (k, extra) in enumerate(((2, 0.0), (5, 0.15), (8, 0.3))):
        proc = subprocess.Popen(
            [*base, *(["--resume"] if i else [])],
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
            env=env,
            cwd=ROOT,
        )
        deadline = time.monotonic() + 900
        while lines(metrics) < k and proc.poll() is None and time.monotonic() < deadline:
            time.sleep(0.02)
        if lines(metrics) < k:
            proc.kill()
            pytest.fail(f"update {k} not logged in time:\n{proc.communicate()[0][-3000:]}")
        cpu = cpu_seconds(proc.pid)
        while cpu_seconds(proc.pid) < cpu + extra and proc.poll() is None:
            time.sleep(0.005)
        proc.kill()
        out, _ = proc.communicate()
        assert proc.returncode == -signal.SIGKILL, out[-3000:]  # killed, not finished
    r = subprocess.run([*base, "--resume"], capture_output=True, text=True, env=env, cwd=ROOT)
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
    logged = [json.loads(x)["update"] for x in metrics.read_text().splitlines()]
    assert logged == list(range(1, updates + 1))  # every update once, in order
    assert not list((run / "ckpt").glob(".*.tmp-*"))
    done = load_checkpoint(run / "ckpt" / "latest.pt")
    # The uninterrupted reference runs as the killed runs did: a `savn train` process with the
    # same environment (an in-process run differs in the last bits: other OpenMP settings).
    ref = [sys.executable, "-m", "savn", "train", "--config", str(tmp_path / "tiny.yaml")]
    ref += ["--run-dir", str(tmp_path / "ref"), "--no-progress"]
    r = subprocess.run(ref, capture_output=True, text=True, env=env, cwd=ROOT)
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
    want = load_checkpoint(tmp_path / "ref" / "ckpt" / "latest.pt")
    assert done["update"] == want["update"] == updates
    for k, v in want["model"].items():
        assert torch.equal(done["model"][k], v), k


def test_corrupt_or_missing_latest_is_named_and_the_previous_one_used(tmp_path, capsys):
    from savn.train import Trainer

    t = Trainer(load_config(tiny_train()), tmp_path / "run", progress=False)
    for _ in range(2):
        t._log(t.train_update())
        t.save()  # latest = update 2, previous = update 1
    ck = tmp_path / "run" / "ckpt"
    metrics = tmp_path / "run" / "metrics.jsonl"
    with open(metrics, "a") as f:
        f.write('{"update": 3, "frames": 48}\n{"update": 4, "fr')  # past the checkpoint, cut
    raw = (ck / "latest.pt").read_bytes()
    (ck / "latest.pt").write_bytes(raw[:-100])
    (ck / ".latest.pt.tmp-999999").write_bytes(raw[:100])  # left by a killed save
    capsys.readouterr()
    r = Trainer(load_config(None), tmp_path / "run", resume=True, progress=False)
    out = capsys.readouterr().out
    assert r.update == 1
    assert "warning" in out and "latest.pt" in out and "corrupt" in out and "previous.pt" in out
    assert [json.loads(x)["update"] for x in metrics.read_text().splitlines()] == [1]
    assert not list(ck.glob(".*.tmp-*"))
    (ck / "latest.pt").unlink()  # a crash between the two renames of a save
    r = Trainer(load_config(None), tmp_path / "run", resume=True, progress=False)
    out = capsys.readouterr().out
    assert r.update == 1 and "latest.pt: missing" in out and "previous.pt" in out


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGUSR1])
def test_stop_signal_saves_at_the_update_boundary(tmp_path, sig):
    from savn.train import Trainer

    t = Trainer(load_config(tiny_train(train={"frames": 160})), tmp_path / "run", progress=False)
    update = t.train_update

    def update_then_signal():
        rec = update()
        if t.update == 2:
            signal.raise_signal(sig)  # arrives mid-run, as a preemption notice would
        return rec

    t.train_update = update_then_signal
    before = signal.getsignal(sig)
    t.run()
    assert t.stopped_by == signal.Signals(sig).name
    assert t.update == 2 < t.total_updates
    assert load_checkpoint(tmp_path / "run" / "ckpt" / "latest.pt")["update"] == 2
    assert signal.getsignal(sig) == before  # the handler is put back
