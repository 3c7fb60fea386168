"""Distributed PPO under torchrun: CleanRL's multi-GPU pieces (`ppo_atari_multigpu.py`), no
more. One process per GPU (or CPU worker), each with its own batch env; initial weights are
equal on every rank (same seed, and broadcast from rank 0), env and sampling seeds are offset
by rank, gradients are averaged by one flat all-reduce per minibatch, advantage statistics
are all-reduced, rank 0 alone writes logs and checkpoints.

`torchrun` sets RANK, WORLD_SIZE, LOCAL_RANK and LOCAL_WORLD_SIZE; without them (plain
`savn train`) everything here is the single-process identity and `savn.train` behaves as
it always did. The PPO minibatch loop must run the same number of minibatches on every rank
(each all-reduce is a collective): every rank has the same config and `train.num_envs`, which
`check_same` verifies at start-up.
"""

from __future__ import annotations

import datetime
import hashlib
import json
import os
import signal
import time
from dataclasses import dataclass, field

import torch
import torch.distributed as dist

from savn import ConfigError

# Ranks' env and action-sampling seeds are `seed + rank * RANK_SEED_STRIDE`: rank 0 keeps the
# run seed (a 1-process torchrun run equals `savn train`), and a seed sweep 0, 1, 2, ... does
# not hand run 1's rank 0 the streams of run 0's rank 1.
RANK_SEED_STRIDE = 1_000_003

# Rank 0 validates while the others wait in the next collective; gloo's and NCCL's default
# timeouts (30 / 10 minutes) are shorter than a long validation.
TIMEOUT_MIN = float(os.environ.get("SAVN_DIST_TIMEOUT_MIN", "120"))


def _env_int(name: str, default: int, environ=None) -> int:
    environ = os.environ if environ is None else environ
    v = environ.get(name)
    if v is None or v == "":
        return default
    try:
        return int(v)
    except ValueError:
        raise ConfigError(f"environment variable {name}: expected an integer, got {v!r}") from None


@dataclass
class Dist:
    """This process's place in the run, and the collectives PPO and the trainer need. With
    `world_size == 1` every method is the identity and no process group exists."""

    rank: int = 0
    world_size: int = 1
    local_rank: int = 0
    local_world_size: int = 1
    backend: str | None = None
    device: torch.device | None = None
    # Seconds spent in gradient all-reduces since the last `take_reduce_s()`.
    reduce_s: float = field(default=0.0, repr=False)

    @property
    def enabled(self) -> bool:
        return self.world_size > 1

    @property
    def is_main(self) -> bool:
        return self.rank == 0

    def seed(self, seed: int) -> int:
        """This rank's env and sampling seed."""
        return int(seed) + self.rank * RANK_SEED_STRIDE

    def cores(self, available: int) -> int:
        """This process's share of the machine's cores (for rayon and torch): the cores
        divided among the processes of this node, at least one."""
        return max(1, available // self.local_world_size)

    # ---------- collectives ----------
    def _tensor(self, values, dtype=torch.float64) -> torch.Tensor:
        t = torch.tensor(values, dtype=dtype)
        return t.to(self.device) if self.backend == "nccl" else t

    def sum(self, values: list[float]) -> list[float]:
        """Element-wise sum over ranks (float64)."""
        if not self.enabled:
            return [float(v) for v in values]
        t = self._tensor(values)
        dist.all_reduce(t)
        return t.cpu().tolist()

    def any(self, flag: bool) -> bool:
        """True on every rank if it is true on any (so all ranks stop at the same update)."""
        if not self.enabled:
            return bool(flag)
        t = self._tensor([1 if flag else 0], torch.int64)
        dist.all_reduce(t, op=dist.ReduceOp.MAX)
        return bool(t.item())

    def broadcast_int(self, value: int) -> int:
        """Rank 0's value on every rank."""
        if not self.enabled:
            return int(value)
        t = self._tensor([int(value)], torch.int64)
        dist.broadcast(t, 0)
        return int(t.item())

    def gather(self, obj) -> list | None:
        """Every rank's `obj` on rank 0 (a list in rank order), None elsewhere."""
        if not self.enabled:
            return [obj]
        out = [None] * self.world_size if self.is_main else None
        dist.gather_object(obj, out, dst=0)
        return out

    def all_gather(self, obj) -> list:
        """Every rank's `obj` on every rank (a list in rank order)."""
        if not self.enabled:
            return [obj]
        out = [None] * self.world_size
        dist.all_gather_object(out, obj)
        return out

    def barrier(self) -> None:
        if self.enabled:
            dist.barrier()

    def broadcast_params(self, module: torch.nn.Module) -> None:
        """Rank 0's parameters and buffers on every rank."""
        if not self.enabled:
            return
        with torch.no_grad():
            for t in [*module.parameters(), *module.buffers()]:
                dist.broadcast(t.data, 0)

    # ---------- what PPO calls ----------
    def mean_std(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor] | None:
        """(mean, unbiased std) of `x` over all ranks' values, or None for fewer than two
        values. One process: `x.mean(), x.std()` exactly as before."""
        if not self.enabled:
            return None if x.numel() <= 1 else (x.mean(), x.std())
        x64 = x.detach().double()
        t = torch.stack([x64.sum(), x64.pow(2).sum(), x64.new_tensor(float(x.numel()))])
        dist.all_reduce(t)
        s, ss, n = t.tolist()
        if n <= 1:
            return None
        mean = s / n
        var = max(ss - n * mean * mean, 0.0) / (n - 1)
        return x.new_tensor(mean), x.new_tensor(var**0.5)

    def average_gradients(self, params: list[torch.Tensor]) -> None:
        """Replaces each parameter's gradient by its mean over ranks: one flat all-reduce
        (a missing gradient counts as zero, so every rank sends the same layout)."""
        if not self.enabled:
            return
        t0 = time.perf_counter()
        grads = [p.grad if p.grad is not None else torch.zeros_like(p) for p in params]
        flat = torch.cat([g.reshape(-1) for g in grads])
        dist.all_reduce(flat)
        flat /= self.world_size
        off = 0
        for p in params:
            n = p.numel()
            g = flat[off : off + n].view_as(p)
            if p.grad is None:
                p.grad = g.clone()
            else:
                p.grad.copy_(g)
            off += n
        if flat.is_cuda:
            torch.cuda.synchronize(flat.device)
        self.reduce_s += time.perf_counter() - t0

    def take_reduce_s(self) -> float:
        s, self.reduce_s = self.reduce_s, 0.0
        return s

    # ---------- start-up ----------
    def check_same(self, what: str, value) -> None:
        """Raises on every rank if the ranks disagree on `value` (a JSON-able value, e.g. the
        config): a config that differs between ranks would deadlock the minibatch loop."""
        if not self.enabled:
            return
        h = hashlib.sha256(json.dumps(value, sort_keys=True, default=str).encode()).hexdigest()
        hs = self.all_gather(h)
        if len(set(hs)) > 1:
            odd = [r for r, x in enumerate(hs) if x != hs[0]]
            raise ConfigError(
                f"distributed run: {what} differs between ranks (rank 0 vs ranks {odd}); "
                "every rank must get the same config and arguments"
            )


def init(device_name: str, environ=None) -> Dist:
    """This process's `Dist`: from torchrun's variables, with the process group started
    (NCCL on CUDA, gloo on CPU) when there is more than one process. Under torchrun each
    rank uses `cuda:LOCAL_RANK`; `train.device` may then say `auto` or `cuda`, not an index."""
    environ = os.environ if environ is None else environ
    world = _env_int("WORLD_SIZE", 1, environ)
    rank = _env_int("RANK", 0, environ)
    local_rank = _env_int("LOCAL_RANK", 0, environ)
    local_world = _env_int("LOCAL_WORLD_SIZE", world, environ)
    if world < 1 or not 0 <= rank < world or not 0 <= local_rank < max(local_world, 1):
        raise ConfigError(
            f"torchrun environment: RANK={rank}, WORLD_SIZE={world}, LOCAL_RANK={local_rank}, "
            f"LOCAL_WORLD_SIZE={local_world} are inconsistent"
        )
    if world == 1:
        return Dist()
    if device_name == "auto":
        device_name = "cuda" if torch.cuda.is_available() else "cpu"
    if device_name.startswith("cuda"):
        if ":" in device_name:
            raise ConfigError(
                f"config `train.device`: {device_name} under torchrun; each rank uses "
                "cuda:LOCAL_RANK, so say `cuda` or `auto`"
            )
        if not torch.cuda.is_available():
            raise ConfigError("config `train.device`: cuda asked for, but CUDA is not available")
        if local_rank >= torch.cuda.device_count():
            raise ConfigError(
                f"torchrun: LOCAL_RANK {local_rank} but this node has "
                f"{torch.cuda.device_count()} GPUs (--nproc_per_node at most the GPU count)"
            )
        device = torch.device("cuda", local_rank)
        torch.cuda.set_device(device)
        backend = "nccl"
    elif device_name == "cpu":
        device, backend = torch.device("cpu"), "gloo"
    else:
        raise ConfigError(f"config `train.device`: expected auto, cpu or cuda, got {device_name}")
    if not dist.is_initialized():
        dist.init_process_group(backend=backend, timeout=datetime.timedelta(minutes=TIMEOUT_MIN))
    return Dist(rank, world, local_rank, local_world, backend, device)


def shutdown() -> None:
    """Ends the process group (if one was started)."""
    if dist.is_available() and dist.is_initialized():
        dist.destroy_process_group()


class StopSignals:
    """SIGTERM and SIGUSR1 (a cluster's preemption notice) ask the run to save a resumable
    state at the next update boundary and exit 0 (habitat-lab's convention). Installed only
    in the main thread; the previous handlers come back on exit."""

    SIGNALS = ("SIGTERM", "SIGUSR1")

    def __init__(self):
        self.received: int | None = None
        self._old: dict = {}

    def _handler(self, signum, frame) -> None:
        self.received = signum

    def __enter__(self) -> StopSignals:
        import threading

        if threading.current_thread() is threading.main_thread():
            for name in self.SIGNALS:
                sig = getattr(signal, name, None)
                if sig is not None:
                    self._old[sig] = signal.signal(sig, self._handler)
        return self

    def __exit__(self, *exc) -> None:
        for sig, old in self._old.items():
            signal.signal(sig, old)
        self._old.clear()

    @property
    def name(self) -> str | None:
        return None if self.received is None else signal.Signals(self.received).name
