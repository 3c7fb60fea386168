"""Distributed PPO (#13) under `torchrun --nproc_per_node=2` on the CPU (gloo), tiny settings:
the ranks keep bit-identical parameters, the all-reduced gradient is the mean of the ranks' own,
ranks play different episodes on their own scenes, SIGTERM stops both ranks with exit status 0
and a resumable state, and the resumed run's next update equals an uninterrupted run's."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch
import yaml
from conftest import ROOT, tiny_train
from savn.rl.checkpoint import load_checkpoint

WORKER = Path(__file__).with_name("dist_worker.py")
FRAMES_PER_UPDATE = 8 * 2 * 2  # rollout steps x envs per rank x ranks
TIMEOUT_S = 900  # per torchrun call; a loaded 2-core machine took 400+ s for 2 updates


def torchrun(args, nproc=2):
    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone"]
    cmd += [f"--nproc_per_node={nproc}", *args]
    env = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONPATH": str(ROOT / "tests")}
    return subprocess.Popen(
        cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env, cwd=ROOT
    )


def finish(proc) -> tuple[int, str]:
    try:
        out, _ = proc.communicate(timeout=TIMEOUT_S)
    except subprocess.TimeoutExpired:
        proc.kill()
        out, _ = proc.communicate()
        pytest.fail(f"torchrun did not finish in {TIMEOUT_S} s:\n{out[-4000:]}")
    return proc.returncode, out


def children(pid: int) -> list[int]:
    """The processes whose parent is `pid` (torchrun's workers)."""
    kids = []
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            stat = (d / "stat").read_text()
        except OSError:
            continue
        if int(stat.rsplit(")", 1)[1].split()[1]) == pid:
            kids.append(int(d.name))
    return kids


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """An interrupted 2-rank `savn train` (SIGTERM to both workers after its first update),
    its resumption for one update, and an uninterrupted 2-rank run to the same update."""
    d = tmp_path_factory.mktemp("dist")
    cfg = tiny_train(train={"frames": FRAMES_PER_UPDATE * 40})
    (d / "tiny.yaml").write_text(yaml.safe_dump(cfg))
    (d / "tiny.json").write_text(json.dumps(cfg))
    run = d / "run"
    train = ["-m", "savn", "train", "--config", str(d / "tiny.yaml")]
    proc = torchrun([*train, "--run-dir", str(run), "--no-progress"])
    deadline = time.monotonic() + TIMEOUT_S
    metrics = run / "metrics.jsonl"
    while not (metrics.exists() and metrics.read_text().count("\n") >= 1):
        if proc.poll() is not None or time.monotonic() > deadline:
            break
        time.sleep(0.05)
    workers = children(proc.pid)
    for pid in workers:  # as Slurm signals every process of a job step
        os.kill(pid, signal.SIGTERM)
    rc, out = finish(proc)
    stopped = load_checkpoint(run / "ckpt" / "latest.pt")
    m = stopped["update"]

    def worker(run_dir, updates, out_dir, *extra):
        args = [str(WORKER), "--config", str(d / "tiny.json"), "--run-dir", str(run_dir)]
        args += ["--updates", str(updates), "--out", str(out_dir), *extra]
        rc, text = finish(torchrun(args))
        assert rc == 0, text[-4000:]
        return [json.loads((out_dir / f"rank-{r}.json").read_text()) for r in range(2)]

    resumed = worker(run, 1, d / "resumed", "--resume")
    ref = worker(d / "ref", m + 1, d / "ref-out")
    return {
        "rc": rc,
        "out": out,
        "workers": workers,
        "stopped": stopped,
        "m": m,
        "resumed": resumed,
        "resumed_ckpt": load_checkpoint(run / "ckpt" / "latest.pt"),
        "ref": ref,
        "ref_ckpt": load_checkpoint(d / "ref" / "ckpt" / "latest.pt"),
        "metrics": [json.loads(x) for x in metrics.read_text().splitlines()],
    }


def test_sigterm_stops_both_ranks_with_exit_0_and_a_resumable_state(runs):
    assert len(runs["workers"]) == 2, runs["out"][-3000:]
    assert runs["rc"] == 0, runs["out"][-3000:]  # torchrun: 0 only if every rank exited 0
    assert "stopped by SIGTERM" in runs["out"], runs["out"][-3000:]
    st = runs["stopped"]
    assert st["kind"] == "savn-train-state" and st["world_size"] == 2 and len(st["ranks"]) == 1
    assert 1 <= runs["m"] < 40
    assert st["frames"] == runs["m"] * FRAMES_PER_UPDATE
    # Rank 0 alone logged, once per update, frames/s summed over the ranks.
    ms = runs["metrics"]
    assert [r["update"] for r in ms] == list(range(1, runs["m"] + 1))
    assert all(r["world_size"] == 2 and "time/allreduce_s" in r for r in ms)
    # frames/s is the sum of the ranks' own, time/total_s their mean time: by the mean of
    # the reciprocals >= the reciprocal of the mean, fps >= all ranks' frames / mean time.
    for r in ms:
        assert r["fps"] >= FRAMES_PER_UPDATE / r["time/total_s"] * (1 - 1e-9), r


def test_resumed_update_matches_an_uninterrupted_run(runs):
    a, b, m = runs["resumed_ckpt"], runs["ref_ckpt"], runs["m"]
    assert runs["resumed"][0]["start_update"] == m
    assert a["update"] == b["update"] == m + 1 and a["frames"] == b["frames"]
    for k in b["model"]:
        assert torch.equal(a["model"][k], b["model"][k]), k
    oa, ob = a["optimizer"], b["optimizer"]
    assert oa["param_groups"] == ob["param_groups"]
    assert oa["state"].keys() == ob["state"].keys()
    for i in ob["state"]:
        for k, v in ob["state"][i].items():
            assert torch.equal(oa["state"][i][k], v), (i, k)
    assert a["env_state"] == b["env_state"]
    assert a["ranks"][0]["env_state"] == b["ranks"][0]["env_state"]
    assert torch.equal(a["sample_gen"], b["sample_gen"])


def test_ranks_keep_identical_parameters_and_average_gradients(runs):
    m = runs["m"]
    for r in runs["ref"]:
        assert r["end_update"] == m + 1
        assert r["params_equal"] == [True] * (m + 1)
        # every minibatch of every epoch: (m + 1) updates x 2 epochs x 2 minibatches
        assert r["grad_checks"] == (m + 1) * 2 * 2
        assert r["grad_equal_mean"], r["grad_max_err"]
        assert r["rank_grads_differ"]  # the ranks really had different data


def test_ranks_play_different_episodes_on_their_own_scenes(runs):
    r0, r1 = runs["ref"]
    assert len(r0["scenes"]) == len(r1["scenes"]) == 1  # 2 train scenes, 2 ranks
    assert r0["scenes"] != r1["scenes"]
    assert r0["first_obs"] != r1["first_obs"]


def test_python_dash_m_savn_is_the_cli():
    r = subprocess.run(
        [sys.executable, "-m", "savn", "--version"], capture_output=True, text=True, timeout=120
    )
    assert r.returncode == 0 and r.stdout.startswith("savn "), r.stderr


def test_advantage_statistics_pool_the_ranks_values(tmp_path):
    import torch.distributed as tdist
    from savn.rl.distributed import Dist

    x = torch.randn(1000, generator=torch.Generator().manual_seed(0)) * 3 + 1
    one = Dist()  # one process: exactly the old x.mean(), x.std()
    m, s = one.mean_std(x)
    assert torch.equal(m, x.mean()) and torch.equal(s, x.std())
    assert one.mean_std(x[:1]) is None
    store = f"file://{tmp_path / 'store'}"
    tdist.init_process_group("gloo", init_method=store, rank=0, world_size=1)
    try:
        # A group of one with `Dist` told there are more ranks: the all-reduce then sums this
        # rank's (sum, sum of squares, count) alone, so the pooled formula must give x's own.
        m2, s2 = Dist(world_size=2, backend="gloo").mean_std(x)
    finally:
        tdist.destroy_process_group()
    assert float(m2) == pytest.approx(float(x.mean()), rel=1e-6)
    assert float(s2) == pytest.approx(float(x.std()), rel=1e-6)


@pytest.mark.parametrize(
    "environ, match",
    [
        ({"WORLD_SIZE": "2", "RANK": "2", "LOCAL_RANK": "0"}, "RANK=2, WORLD_SIZE=2"),
        ({"WORLD_SIZE": "two"}, "WORLD_SIZE: expected an integer"),
        ({"WORLD_SIZE": "2", "RANK": "1", "LOCAL_RANK": "1"}, "train.device.*cuda:LOCAL_RANK"),
    ],
)
def test_bad_torchrun_settings_are_named(environ, match):
    from savn import ConfigError
    from savn.rl.distributed import init

    device = "cuda:1" if "LOCAL_RANK" in environ and environ.get("RANK") == "1" else "cpu"
    with pytest.raises(ConfigError, match=match):
        init(device, environ=environ)
