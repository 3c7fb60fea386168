"""Run by tests/test_distributed.py under `torchrun --nproc_per_node=2`: trains a config on
every rank for a number of updates (or resumes a run) and checks, on every minibatch, that the
all-reduced gradient equals the mean of the ranks' own gradients, and after every update that
the ranks' parameters are bit-identical. Each rank writes what it saw to OUT/rank-R.json; rank
0 saves the run's checkpoint at the end."""

from __future__ import annotations

import argparse
import hashlib
import json
from pathlib import Path

import torch
from savn.config import load_config
from savn.rl import distributed
from savn.train import Trainer


def flat(tensors) -> torch.Tensor:
    return torch.cat([t.detach().reshape(-1) for t in tensors])


def main() -> int:
    p = argparse.ArgumentParser()
    p.add_argument("--config", required=True, help="JSON config file")
    p.add_argument("--run-dir", required=True)
    p.add_argument("--updates", type=int, required=True)
    p.add_argument("--resume", action="store_true")
    p.add_argument("--out", required=True)
    a = p.parse_args()
    cfg = load_config(json.loads(Path(a.config).read_text()))
    t = Trainer(cfg, a.run_dir, resume=a.resume, progress=False)
    d = t.dist
    seen = {
        "rank": d.rank,
        "world_size": d.world_size,
        "start_update": t.update,
        "scenes": sorted(s.id for s in t.env.scenes()),
        "first_obs": hashlib.sha256(t.obs["audio"].tobytes()).hexdigest(),
        "grad_checks": 0,
        "grad_equal_mean": True,
        "grad_max_err": 0.0,
        "rank_grads_differ": False,
        "params_equal": [],
    }
    reduce = d.average_gradients

    def checked(params):
        local = flat(p.grad if p.grad is not None else torch.zeros_like(p) for p in params)
        reduce(params)
        every = d.all_gather(local.clone())
        mean = torch.stack(every).mean(0)
        reduced = flat(p.grad for p in params)
        seen["grad_checks"] += 1
        seen["grad_equal_mean"] &= bool(torch.equal(reduced, mean))
        seen["grad_max_err"] = max(seen["grad_max_err"], float((reduced - mean).abs().max()))
        seen["rank_grads_differ"] |= not torch.equal(every[0], every[-1])

    d.average_gradients = checked  # what PPO.update calls on every minibatch
    for _ in range(a.updates):
        t.train_update()
        params = flat(t.agent.state_dict().values()).float()
        every = d.all_gather(params)
        seen["params_equal"].append(all(torch.equal(every[0], x) for x in every))
    t.save()
    seen["end_update"] = t.update
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / f"rank-{d.rank}.json").write_text(json.dumps(seen))
    distributed.shutdown()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
