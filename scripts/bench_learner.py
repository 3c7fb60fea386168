"""The PPO learner alone, without an env: what one epoch of recurrent minibatches costs per
sample for avnav-label on the default sensors, and what its parts cost.

    .venv/bin/python scripts/bench_learner.py                # GRU and learner, 2 threads
    .venv/bin/python scripts/bench_learner.py --threads 1 --episode-len 4 30 150

Rows: the GRU alone (forward + backward of one [150, 4, 1024] minibatch) with
`savn.models.gru.masked_gru` against `nn.GRU` called once per stretch without an episode start
(the implementation before it), then the whole update (4 minibatches of 4 envs x 150 steps,
synthetic observations) with and without `savn.train.keep_freed_memory`, each in a fresh
process since glibc's settings cannot be undone, with the minor page faults per epoch.
Synthetic episode starts: env i starts episodes at steps i * 7 mod L, every L steps.
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import time


def _starts(t_len: int, n: int, ep_len: int):
    import torch

    first = torch.zeros(t_len, n, dtype=torch.bool)
    for i in range(n):
        first[(i * 7) % ep_len :: ep_len, i] = True
    return first


def _best(fn, reps: int = 5) -> float:
    fn()
    ts = []
    for _ in range(reps):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    return min(ts)


def gru_rows(ep_lens) -> list[dict]:
    import torch
    from savn.models.gru import masked_gru, segment_gru

    gru = torch.nn.GRU(1024, 512)
    t_len, n = 150, 4
    x = torch.randn(t_len, n, 1024, requires_grad=True)
    h0 = torch.zeros(n, 512)
    rows = []
    for ep in ep_lens:
        first = _starts(t_len, n, ep)
        for name, fn in (("nn.GRU per segment", segment_gru), ("masked_gru", masked_gru)):

            def run(fn=fn, first=first):
                out, _ = fn(gru, x, h0, first)
                out.sum().backward()

            s = _best(run)
            rows.append(
                {"part": "gru", "impl": name, "episode_len": ep, "ms_per_sample": s / 600e-3}
            )
    return rows


def learner_row(ep_len: int, keep: bool) -> dict:
    import torch
    from savn.config import load_config
    from savn.models import build_agent
    from savn.rl.ppo import PPO
    from savn.rl.storage import RolloutStorage
    from savn.train import keep_freed_memory

    if keep:
        keep_freed_memory()
    cfg = load_config(None, ())
    shapes = {"rgb": (64, 64, 3), "depth": (64, 64, 1), "audio": (2, 65, 26)}
    torch.manual_seed(0)
    agent = build_agent("avnav-label", cfg.model, shapes, 10, seed=0)
    t_len, n = cfg.ppo.rollout_steps, 16
    specs = {
        "rgb": ((64, 64, 3), torch.uint8),
        "audio": ((2, 65, 26), torch.float32),
        "target_class": ((), torch.long),
        "classes_present": ((10,), torch.float32),
    }
    specs = {k: v for k, v in specs.items() if k in agent.train_keys()}
    st = RolloutStorage(t_len, n, specs, agent.hidden_size, "cpu")
    st.obs["rgb"].random_(0, 255)
    st.obs["audio"].uniform_(0, 1)
    st.first.copy_(_starts(t_len, n, ep_len))
    st.valid[:] = True
    st.advantages.normal_()
    st.returns.normal_()
    ppo = PPO(agent, cfg.ppo, 100)
    gen = torch.Generator().manual_seed(0)

    def epoch():
        for mb in st.minibatches(cfg.ppo.num_minibatches, gen):
            loss, _ = ppo.losses(mb, 0.1)
            ppo.optimizer.zero_grad(set_to_none=True)
            loss.backward()
            torch.nn.utils.clip_grad_norm_(ppo.params, cfg.ppo.max_grad_norm)
            ppo.optimizer.step()

    epoch()
    f0 = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
    s = _best(epoch, reps=3)
    faults = (resource.getrusage(resource.RUSAGE_SELF).ru_minflt - f0) / 4
    per = s / (t_len * n)
    return {
        "part": "update",
        "impl": "keep_freed_memory" if keep else "glibc defaults",
        "episode_len": ep_len,
        "ms_per_sample": per * 1e3,
        "ms_per_frame_4_epochs": per * 1e3 * cfg.ppo.epochs,
        "minor_faults_per_epoch": faults,
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--threads", type=int, default=2, help="torch intra-op threads")
    ap.add_argument("--episode-len", type=int, nargs="+", default=[4, 30, 150])
    ap.add_argument("--child", default=None, help=argparse.SUPPRESS)
    args = ap.parse_args()
    import torch

    torch.set_num_threads(args.threads)
    if args.child:  # one learner row in this fresh process
        ep, keep = args.child.split(",")
        print(json.dumps(learner_row(int(ep), keep == "1")))
        return 0
    rows = gru_rows(args.episode_len)
    for ep in args.episode_len:
        for keep in (0, 1):
            cmd = [sys.executable, __file__, "--threads", str(args.threads)]
            out = subprocess.run([*cmd, "--child", f"{ep},{keep}"], capture_output=True, text=True)
            if out.returncode != 0:
                print(out.stderr, file=sys.stderr)
                return 1
            rows.append(json.loads(out.stdout.strip().splitlines()[-1]))
    for r in rows:
        extra = ""
        if r["part"] == "update":
            extra = (
                f"  ({r['ms_per_frame_4_epochs']:.2f} ms/frame over 4 epochs, "
                f"{r['minor_faults_per_epoch']:.0f} minor faults/epoch)"
            )
        print(
            f"{r['part']:6s} {r['impl']:20s} episodes of {r['episode_len']:3d}: "
            f"{r['ms_per_sample']:.3f} ms/sample{extra}"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
