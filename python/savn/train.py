"""`savn train`: one run directory per run, the one PPO for every learned agent.

run_dir/
  config.yaml        the resolved config (what ran)
  metrics.jsonl      one JSON line per update (losses, episode stats, frames/s, env vs learner)
  eval.jsonl         one line per validation
  tb/                TensorBoard events (the same scalars)
  ckpt/latest.pt     resumable state (model, optimiser, counters, RNGs, the env's state,
                     the current observation and GRU state); ckpt/previous.pt the one before
  ckpt/best.pt       the weights with the best validation SPL

Under torchrun (`savn.rl.distributed`) every rank runs this loop on its own envs; rank 0 alone
writes the run directory, and its checkpoints hold every rank's env state, so a resumed run of
the same size continues exactly. SIGTERM or SIGUSR1 saves at the next update boundary and
ends the run with exit status 0 (see docs/distributed.md).
"""

from __future__ import annotations

import json
import math
import os
import random
import time
import weakref
from collections import deque
from pathlib import Path

import numpy as np
import torch
from torch.nn import utils as nn_utils

from savn import ConfigError, bake
from savn.allocator import keep_freed_memory
from savn.config import Config, env_value, load_config
from savn.evaluate import INFO_OBS, AgentRunner, eval_env, evaluate, obs_to_torch
from savn.fileio import write_text_atomic
from savn.models import LEARNED, build_agent, check_agent, required_sensors
from savn.models.policy import GOAL_DIM, goal_vector
from savn.rl import distributed
from savn.rl.checkpoint import CheckpointError, load_checkpoint, save_atomic
from savn.rl.ppo import PPO
from savn.rl.storage import PinnedStaging, RolloutStorage

INFO_KEYS = ("is_first", "on_target", "classes_present", "target_class")


def available_cores() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        return os.cpu_count() or 1


def resolve_device(name: str) -> torch.device:
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name.startswith("cuda") and not torch.cuda.is_available():
        raise ConfigError(f"config `train.device`: {name} asked for, but CUDA is not available")
    return torch.device(name)


def set_env_threads(cfg: Config, cores: int | None = None) -> None:
    """The env's rayon pool: every core this process may use (`cores`, default all; under
    torchrun its share of the node), since env and policy take turns within a step and do not
    compete, unless `train.env_threads` or `env.num_threads` says otherwise."""
    if "num_threads" not in cfg.env:
        cfg.env["num_threads"] = cfg.train.env_threads or cores or available_cores()


def measure_torch_threads(
    agent, storage, device, reps: int = 2, cores: int | None = None
) -> tuple[int, dict]:
    """Chooses torch's intra-op thread count by timing one forward + backward of a PPO
    minibatch at each candidate count (1, 2, 4, ... up to the cores). On an idle 2-core VM
    two threads won; with a second busy process on the machine one thread ran 2-3x faster
    (small GEMMs whose threads wait on a busy core), so this is measured, not assumed."""
    cores = cores or available_cores()
    if device.type != "cpu" or cores == 1:
        torch.set_num_threads(cores)
        return cores, {}
    cands = sorted({1, *[c for c in (2, 4, 8, 16, 32, 64) if c <= cores], cores})
    mb = next(storage.minibatches(max(1, storage.num_envs // 4), torch.Generator()))
    times = {}
    for c in cands:
        torch.set_num_threads(c)
        best = float("inf")
        for _ in range(reps):
            t0 = time.perf_counter()
            out = agent(mb["obs"], mb["h0"], mb["first"])
            (out.logits.float().sum() + out.value.float().sum()).backward()
            best = min(best, time.perf_counter() - t0)
        times[c] = best
    agent.zero_grad(set_to_none=True)
    n = min(times, key=times.get)
    torch.set_num_threads(n)
    return n, times


def prepare_config(cfg: Config, agent: str | None = None) -> Config:
    """The config with the agent chosen and the sensors it reads switched on."""
    d = cfg.to_dict()
    if agent is not None:
        d["model"]["agent"] = agent
    check_agent(d["model"]["agent"])
    cfg = load_config(d)
    sensors = list(env_value(cfg, "sensors"))
    for s in required_sensors(cfg.model.agent, cfg.model):
        if s not in sensors:
            sensors.append(s)
    cfg.env["sensors"] = sensors
    return cfg


def obs_shapes(env) -> dict[str, tuple]:
    return {k: tuple(v.shape) for k, v in env.single_observation_space.spaces.items() if v.shape}


def agent_from_checkpoint(path, device="cpu"):
    """(agent, config) of a policy checkpoint (`ckpt/best.pt`, `ckpt/latest.pt`, or a run
    directory, meaning its best checkpoint)."""
    p = Path(path)
    if p.is_dir():
        for name in ("best.pt", "latest.pt"):
            if (p / "ckpt" / name).is_file():
                p = p / "ckpt" / name
                break
        else:
            raise FileNotFoundError(f"run directory {path}: no ckpt/best.pt or ckpt/latest.pt")
    ck = load_checkpoint(p)
    if ck.get("kind") not in ("savn-policy", "savn-train-state"):
        raise CheckpointError(f"checkpoint {p}: not a policy checkpoint (kind {ck.get('kind')!r})")
    cfg = load_config(ck["config"])
    extractor = None
    if ck.get("extractor_meta"):
        from savn.models.unet import UNetExtractor

        extractor = UNetExtractor.from_meta(ck["extractor_meta"])
    agent = build_agent(
        ck["agent"], cfg.model, ck["obs_shapes"], ck["num_classes"], extractor=extractor
    )
    try:
        agent.load_state_dict(ck["model"])
    except RuntimeError as e:
        raise CheckpointError(
            f"checkpoint {p}: weights do not fit agent {ck['agent']}: {e}"
        ) from None
    agent.to(device)
    # What `savn eval` checks against its own evaluation (savn.commands.train).
    agent.checkpoint_path = p
    agent.checkpoint_info = {
        "classes": ck.get("classes"),
        "sounds": ck.get("sounds"),
        "obs_shapes": ck["obs_shapes"],
    }
    return agent, cfg


def _take_run_lock(run_dir: Path):
    """The run directory's lock (`savn.runlock`), taken by the process that writes it (rank 0
    under torchrun; the other ranks write nothing): RunLockError naming the owner if another
    process holds it."""
    from savn import runlock

    if os.environ.get("RANK", "0") != "0":
        return None
    lock = runlock.acquire(run_dir)
    if lock.stale:
        print(f"savn: note: {lock.stale}")
    return lock


class TrainingDiverged(ConfigError):
    """A non-finite loss, gradient norm, parameter or observation: the run stops at that
    update, its last good checkpoint kept."""


# The config field that scales each PPO statistic (named when it goes non-finite).
_STAT_FIELDS = {
    "value_loss": "ppo.value_coef",
    "entropy": "ppo.entropy_coef",
    "stop_loss": "ppo.stop_coef",
    "goal_loss": "model.goal_coef",
    "disentangle": "model.alpha",
    "grad_norm": "ppo.max_grad_norm / ppo.lr",
}


def _check_finite_update(trainer, stats: dict) -> None:
    """TrainingDiverged naming the non-finite statistics of an update (and the fields that
    scale them) or the parameters it made non-finite."""
    bad = [k for k, v in stats.items() if not math.isfinite(float(v))]
    params = [n for n, p in trainer.agent.named_parameters() if not torch.isfinite(p).all()]
    if not bad and not params:
        return
    what = [
        f"{k} = {stats[k]}" + (f" ({_STAT_FIELDS[k]})" if k in _STAT_FIELDS else "") for k in bad
    ]
    if params:
        what.append(f"parameters {', '.join(params[:5])}{' ...' if len(params) > 5 else ''}")
    c = trainer.cfg
    coefs = {
        "ppo.value_coef": c.ppo.value_coef,
        "ppo.entropy_coef": c.ppo.entropy_coef,
        "ppo.stop_coef": c.ppo.stop_coef,
        "model.alpha": c.model.alpha,
        "model.goal_coef": c.model.goal_coef,
        "ppo.lr": c.ppo.lr,
    }
    big = ", ".join(f"{k} = {v:g}" for k, v in sorted(coefs.items(), key=lambda kv: -kv[1]))
    raise TrainingDiverged(
        f"update {trainer.update + 1}: non-finite {'; '.join(what)} (the loss's scales, largest "
        f"first: {big}): the run stops here; {_last_good(trainer)}, nothing of this update saved"
    )


def _last_good(trainer) -> str:
    p = trainer.run_dir / "ckpt" / "latest.pt"
    return f"its last good checkpoint {p} is kept" if p.exists() else "no checkpoint was written"


def _check_finite_inputs(trainer, x: dict, logp) -> None:
    """Before sampling from the policy: TrainingDiverged naming a non-finite observation (a
    sound bank scaled too far, say) or non-finite action probabilities."""
    if bool(torch.isfinite(logp).all()):
        return
    obs = [k for k, v in x.items() if v.is_floating_point() and not bool(torch.isfinite(v).all())]
    cause = (
        f"observation(s) {', '.join(obs)} hold NaN or inf (the sound bank, sounds.*, and env "
        "audio settings feed `audio`)"
        if obs
        else "action probabilities from finite observations (the weights went non-finite)"
    )
    raise TrainingDiverged(
        f"update {trainer.update + 1}: non-finite {cause}: the run stops here; "
        f"{_last_good(trainer)}"
    )


def _sounds_identity(cfg: Config) -> dict:
    """The sound bank and split a checkpoint was trained on (checked by `savn eval`)."""
    from savn.evaluate import bank_identity

    b = bank_identity(cfg)
    return {"bank": b["name"], "bank_sha256": b["sha256"], "split": cfg.sounds.split}


class Trainer:
    def __init__(
        self,
        cfg: Config,
        run_dir,
        resume: bool = False,
        progress: bool = True,
        frames: int | None = None,
        request=None,
    ):
        """`cfg`: the run's config (ignored on `resume`, which continues the run as recorded;
        `frames` then extends or shortens its budget, and `request` (a
        `savn.resume.ResumeRequest`) is what the resume was asked with: refused where it
        changes what ran). The run directory is locked (`savn.runlock`) from here until
        `close()` or the end of the process."""
        self.run_dir = Path(run_dir)
        if resume and not self.run_dir.is_dir():
            raise FileNotFoundError(f"run directory {self.run_dir}: not found (nothing to resume)")
        self._lock = _take_run_lock(self.run_dir)
        try:
            self._setup(cfg, resume, progress, frames, request)
        except BaseException:
            self.close()
            raise
        if self._lock is not None:
            weakref.finalize(self, self._lock.release)

    def close(self) -> None:
        """Releases the run directory (also done when the trainer is freed or the process
        ends)."""
        lock, self._lock = getattr(self, "_lock", None), None
        if lock is not None:
            lock.release()

    def _setup(self, cfg, resume, progress, frames, request) -> None:
        from savn import resume as resuming

        self.progress = progress
        self.stopped_by = None  # the signal that ended `run` early, if one did
        ckdir = self.run_dir / "ckpt"
        state = None
        notes = []
        if resume:
            state, notes = self._load_resume(ckdir)
            recorded = (
                state["config"] if state is not None else resuming.recorded_from_yaml(self.run_dir)
            )
            cfg = resuming.resumed_config(recorded, self.run_dir, request, frames)
        else:
            cfg = prepare_config(cfg)
            if any((self.run_dir / f).exists() for f in ("config.yaml", "metrics.jsonl", "ckpt")):
                raise ConfigError(
                    f"run directory {self.run_dir}: holds a run already (config.yaml / "
                    "metrics.jsonl / ckpt); pass --resume to continue it or choose another "
                    "--run-dir"
                )
        if cfg.model.agent not in LEARNED:
            raise ConfigError(
                f"config `model.agent`: {cfg.model.agent} is a baseline; nothing to train "
                "(evaluate it with `savn eval --agent`)"
            )
        self.cfg = cfg
        self.dist = distributed.init(cfg.train.device)
        self.device = self.dist.device or resolve_device(cfg.train.device)
        # Ranks must agree on the config and on resuming (else the minibatch loops differ);
        # the check is also the barrier before rank 0 writes into the run directory.
        self.dist.check_same(
            "the config or --resume", [cfg.to_dict(), None if state is None else state["update"]]
        )
        if self.dist.is_main:
            for note in notes:
                print(f"savn: warning: {note}")
        cores = self.dist.cores(available_cores())
        set_env_threads(cfg, cores)
        keep_freed_memory()
        try:
            torch.set_num_interop_threads(1)  # nothing runs beside a forward pass
        except RuntimeError:  # already set in this process
            pass
        seed = self.dist.seed(cfg.train.seed)  # env and sampling streams: offset by rank
        torch.manual_seed(cfg.train.seed)  # the same initial weights on every rank
        np.random.seed(seed)
        random.seed(seed)
        from savn.envs import make_vector_env

        self.env = make_vector_env(self._rank_env_config(cfg), num_envs=cfg.train.num_envs)
        if self.dist.is_main:
            gone, n = bake.missing(cfg, self.env.scenes())
            if gone:
                print(
                    f"savn: note: {gone} of {n} train scenes have no bake for these audio "
                    "settings, so every new source is ray-traced (slow while episodes are "
                    "short): `savn acoustics bake` with this config precomputes them once"
                )
        self.num_envs = self.env.num_envs
        self.shapes = obs_shapes(self.env)
        self.agent = build_agent(
            cfg.model.agent, cfg.model, self.shapes, len(self.env.classes), seed=cfg.train.seed
        ).to(self.device)
        self.dist.broadcast_params(self.agent)
        self.forward = self.agent
        if cfg.train.compile:
            self.forward = torch.compile(self.agent)
        t, n = cfg.ppo.rollout_steps, self.num_envs
        self.frames_per_update = t * n * self.dist.world_size  # all ranks' frames
        # The warm-up's rollouts (whole ones) count in the budget; PPO gets the rest.
        self.warmup_rollouts = math.ceil(cfg.warmup.frames / self.frames_per_update)
        ppo_frames = cfg.train.frames - self.warmup_rollouts * self.frames_per_update
        self.total_updates = max(1, math.ceil(ppo_frames / self.frames_per_update))
        self.ppo = PPO(self.agent, cfg.ppo, self.total_updates, self.dist, self.forward)
        specs = {}
        for k in self.agent.train_keys():
            if k == "goal":
                specs[k] = ((GOAL_DIM,), torch.float32)
            elif k == "classes_present":
                specs[k] = ((len(self.env.classes),), torch.float32)
            elif k == "target_class":
                specs[k] = ((), torch.long)
            elif k in self.agent.derived:
                src = self.env.single_observation_space[self.agent.derived[k]]
                specs[k] = (tuple(src.shape), torch.float32)
            else:
                sp = self.env.single_observation_space[k]
                specs[k] = (tuple(sp.shape), getattr(torch, np.dtype(sp.dtype).name))
        self.specs = specs
        self.storage = RolloutStorage(t, n, specs, self.agent.hidden_size, self.device)
        # One pinned host-to-device copy per step on CUDA; on the CPU tensors view the numpy
        # arrays (no copy at all).
        self.staging = PinnedStaging(self.device) if self.device.type == "cuda" else None
        self.sample_gen = torch.Generator().manual_seed(seed)
        self.mb_gen = torch.Generator().manual_seed(seed + 1)
        self.update = 0
        self.frames = 0
        self.warmed_up = self.warmup_rollouts == 0
        self.best_spl = -1.0
        self.recent = deque(maxlen=100)
        self.ep_return = np.zeros(n, dtype=np.float64)
        self.eval_env = None
        if state is not None:
            self._restore(state)
            if self.dist.is_main:
                self._trim_logs()
                self._record_config()
        else:
            if self.dist.is_main and resume:
                self._trim_logs()  # no checkpoint yet: the run starts again at update 0
            if self.dist.is_main:
                self.run_dir.mkdir(parents=True, exist_ok=True)
                write_text_atomic(self.run_dir / "config.yaml", cfg.to_yaml())
            self.obs, self.info = self.env.reset(seed=seed)
            self.hidden = self.agent.initial_state(n, self.device)
            self.prev_done = np.zeros(n, dtype=bool)
        self.writer = None
        if cfg.train.torch_threads:
            torch.set_num_threads(cfg.train.torch_threads)
            self.threads, self.thread_times = cfg.train.torch_threads, {}
        else:
            self.threads, self.thread_times = measure_torch_threads(
                self.agent, self.storage, self.device, cores=cores
            )
            if self.dist.enabled:
                # One count on every rank: a reduction's rounding may depend on it, and the
                # ranks' parameters must stay bit-identical.
                self.threads = self.dist.broadcast_int(self.threads)
                torch.set_num_threads(self.threads)

    def _rank_env_config(self, cfg: Config) -> Config:
        """The config of this rank's training env: under torchrun with at least as many
        train scenes as ranks, rank r trains on the train scenes k with k % world == r
        (`env.scenes.num_shards/shard`); with fewer, every rank sees every scene (with its
        own seed). The run's own config (saved, used for validation) is never sharded."""
        world = self.dist.world_size
        if world == 1 or env_value(cfg, "scenes.num_shards") != 1:
            return cfg
        train = env_value(cfg, "scenes.train")  # a count, or a list of scene files
        n_train = len(train) if isinstance(train, list) else train
        if n_train < world:
            if self.dist.is_main:
                print(
                    f"savn: note: {n_train} train scenes for {world} "
                    "ranks: every rank trains on every scene (with its own seed)"
                )
            return cfg
        d = cfg.to_dict()
        d["env"].setdefault("scenes", {}).update(num_shards=world, shard=self.dist.rank)
        return load_config(d, ())

    # ---------- checkpoints ----------
    def _record_config(self) -> None:
        """config.yaml says what runs (a resume may have changed its budget or cadence)."""
        p = self.run_dir / "config.yaml"
        text = self.cfg.to_yaml()
        if not p.is_file() or p.read_text() != text:
            write_text_atomic(p, text)

    def _load_resume(self, ckdir: Path) -> tuple[dict | None, list[str]]:
        """The newest good training state (latest.pt, else previous.pt) and warnings naming
        what was skipped. A crash between the two renames of `save` leaves previous.pt only."""
        errors = []
        if not any((ckdir / n).exists() for n in ("latest.pt", "previous.pt")):
            if (self.run_dir / "config.yaml").is_file():
                # Stopped before its first checkpoint (a config error at the first validation,
                # a crash): the run restarts from update 0 as recorded.
                return None, [
                    f"run directory {self.run_dir}: no checkpoint yet; the run starts again "
                    "from update 0 as recorded in config.yaml"
                ]
        for name in ("latest.pt", "previous.pt"):
            p = ckdir / name
            if not p.exists():
                if name == "latest.pt" and (ckdir / "previous.pt").exists():
                    errors.append(f"checkpoint {p}: missing (the run stopped while saving?)")
                continue
            try:
                ck = load_checkpoint(p)
                if ck.get("kind") != "savn-train-state":
                    raise CheckpointError(f"checkpoint {p}: not a training state")
                notes = [f"{errors[-1]}; resuming from {p}"] if errors else []
                return ck, notes
            except CheckpointError as e:
                errors.append(str(e))
        if errors:
            raise CheckpointError("; ".join(errors) + " (no good checkpoint to resume from)")
        raise FileNotFoundError(
            f"run directory {ckdir.parent}: nothing to resume (no ckpt/latest.pt)"
        )

    def _trim_logs(self) -> None:
        """After a crash the logs may run past the checkpoint resumed from (updates that will
        be redone) or end in a half-written line: keep the lines up to the checkpoint's
        update, so every update is logged once. Also removes temp files of an interrupted
        save."""
        for f in (self.run_dir / "ckpt").glob(".*.tmp-*"):
            f.unlink(missing_ok=True)
        for fname in ("metrics.jsonl", "eval.jsonl"):
            p = self.run_dir / fname
            if not p.exists():
                continue
            keep = []
            for line in p.read_text().splitlines():
                try:
                    rec = json.loads(line)
                except json.JSONDecodeError:
                    continue  # a line cut off by the crash
                if isinstance(rec, dict) and rec.get("update", 0) <= self.update:
                    keep.append(line)
            text = "".join(x + "\n" for x in keep)
            if text != p.read_text():
                write_text_atomic(p, text)

    def _policy_payload(self) -> dict:
        ext = getattr(self.agent, "extractor", None)
        return {
            "kind": "savn-policy",
            "agent": self.cfg.model.agent,
            "privileged": self.agent.privileged,
            "config": self.cfg.to_dict(),
            "obs_shapes": self.shapes,
            "num_classes": len(self.env.classes),
            "classes": list(self.env.classes),
            "sounds": _sounds_identity(self.cfg),
            "extractor_meta": ext.meta() if ext is not None else None,
            "model": self.agent.state_dict(),
            "update": self.update,
            "frames": self.frames,
        }

    def _rank_state(self) -> dict:
        """What differs between ranks: the env, the streams, the current observation."""
        return {
            "sample_gen": self.sample_gen.get_state(),
            "mb_gen": self.mb_gen.get_state(),
            "torch_rng": torch.get_rng_state(),
            "numpy_rng": np.random.get_state(),
            "python_rng": random.getstate(),
            "env_state": self.env.get_state(),
            "obs": {k: np.array(v) for k, v in self.obs.items()},
            "info": {k: np.array(self.info[k]) for k in INFO_KEYS},
            "hidden": self.hidden.detach().cpu().clone(),
            "prev_done": self.prev_done.copy(),
            "ep_return": self.ep_return.copy(),
        }

    def save(self) -> Path | None:
        """Writes ckpt/latest.pt (the old one becomes previous.pt). Every rank calls it (it
        gathers their states); rank 0 writes and returns the path, the others None."""
        ranks = self.dist.gather(self._rank_state())
        if not self.dist.is_main:
            return None
        ckdir = self.run_dir / "ckpt"
        latest = ckdir / "latest.pt"
        state = {
            **self._policy_payload(),
            "kind": "savn-train-state",
            "optimizer": self.ppo.optimizer.state_dict(),
            "best_spl": self.best_spl,
            "warmed_up": self.warmed_up,
            **ranks[0],
            "recent": list(self.recent),
            "world_size": self.dist.world_size,
        }
        if len(ranks) > 1:
            state["ranks"] = ranks[1:]  # rank r > 0 at index r - 1
        if latest.exists():
            os.replace(latest, ckdir / "previous.pt")
        save_atomic(latest, state)
        return latest

    def _restore(self, st: dict) -> None:
        world = int(st.get("world_size", 1))
        if world != self.dist.world_size:
            raise CheckpointError(
                f"run directory {self.run_dir}: the checkpoint was written by a run of {world} "
                f"process(es), this one has {self.dist.world_size}; resume with the same "
                "torchrun size (each rank continues its own envs)"
            )
        rs = st if self.dist.rank == 0 else st["ranks"][self.dist.rank - 1]
        try:
            self.agent.load_state_dict(st["model"])
            self.ppo.optimizer.load_state_dict(st["optimizer"])
            self.env.set_state(rs["env_state"])
        except (RuntimeError, ValueError, KeyError) as e:
            raise CheckpointError(
                f"run directory {self.run_dir}: the checkpoint does not fit this run: {e}"
            ) from None
        self.update, self.frames, self.best_spl = st["update"], st["frames"], st["best_spl"]
        self.warmed_up = bool(st.get("warmed_up", True))
        self.sample_gen.set_state(rs["sample_gen"])
        self.mb_gen.set_state(rs["mb_gen"])
        torch.set_rng_state(rs["torch_rng"])
        np.random.set_state(rs["numpy_rng"])
        random.setstate(rs["python_rng"])
        self.obs, self.info = dict(rs["obs"]), dict(rs["info"])
        self.hidden = rs["hidden"].to(self.device)
        self.prev_done = rs["prev_done"].copy()
        self.ep_return = rs["ep_return"].copy()
        self.recent = deque(st["recent"], maxlen=100)

    # ---------- one update ----------
    def collect(self, storage: RolloutStorage | None = None, random_walk: bool = False) -> dict:
        """One rollout of `ppo.rollout_steps` steps into `storage` (default the PPO's).
        `random_walk`: the warm-up's actions (Stop with probability warmup.stop_prob, else a
        uniform move) instead of the policy's, which is not run; its episodes are not counted
        in the training statistics."""
        agent, n = self.agent, self.num_envs
        st = self.storage if storage is None else storage
        if random_walk:
            p_stop = self.cfg.warmup.stop_prob
            walk = torch.tensor([p_stop, *[(1.0 - p_stop) / 3.0] * 3]).repeat(n, 1)
            self.hidden = agent.initial_state(n, self.device)
        keys = [k for k in agent.train_keys() if k not in agent.derived]
        env_s = learn_s = 0.0
        st.h0.copy_(self.hidden)
        finished, stops, steps_valid = [], 0, 0
        agent.eval()
        for t in range(st.steps):
            t0 = time.perf_counter()
            if "goal" in keys:
                self.info["goal"] = self._goal_targets()
            valid = ~self.prev_done
            x, first, valid_t, on_t = self._step_inputs(keys, valid)
            with torch.inference_mode():
                x = {**x, **agent.precompute(x)}
                st.insert_obs(t, x, first, valid_t, on_t)
                if random_walk:
                    action = torch.multinomial(walk, 1, generator=self.sample_gen)
                    logp = value = torch.zeros(n, device=self.device)
                else:
                    out = self.forward(x, self.hidden, first.view(1, n))
                    logp_all = torch.log_softmax(out.logits.float(), dim=-1)
                    _check_finite_inputs(self, x, logp_all)
                    action = torch.multinomial(logp_all.exp().cpu(), 1, generator=self.sample_gen)
                    logp = logp_all.gather(1, action.to(self.device)).squeeze(1)
                    value = out.value.float()
                    self.hidden = out.hidden
            a = action.squeeze(1).numpy()
            t1 = time.perf_counter()
            obs, reward, term, trunc, info = self.env.step(a)
            t2 = time.perf_counter()
            st.insert_step(
                t,
                action.squeeze(1).to(self.device),
                logp,
                value,
                torch.from_numpy(np.asarray(reward, dtype=np.float32)).to(self.device),
                torch.from_numpy(term).to(self.device),
                torch.from_numpy(trunc).to(self.device),
            )
            stops += int(((a == 0) & valid).sum())
            steps_valid += int(valid.sum())
            self.ep_return += np.where(valid, reward, 0.0)
            done = term | trunc
            for i in np.flatnonzero(done):
                finished.append(
                    {
                        "reward": float(self.ep_return[i]),
                        "success": float(info["success"][i]),
                        "spl": float(info["spl"][i]),
                        "sna": float(info["sna"][i]),
                        "length": int(info["num_actions"][i]),
                    }
                )
                self.ep_return[i] = 0.0
            self.prev_done = done
            self.obs, self.info = obs, info
            env_s += t2 - t1
            learn_s += t1 - t0
        t0 = time.perf_counter()
        if "goal" in keys:
            self.info["goal"] = self._goal_targets()
        if not random_walk:  # the warm-up needs no returns
            with torch.inference_mode():
                x, first, _, _ = self._step_inputs(keys, ~self.prev_done)
                last_value = self.forward(x, self.hidden, first.view(1, n)).value.float()
            st.compute_returns(last_value.clone(), self.cfg.ppo.gamma, self.cfg.ppo.gae_lambda)
        learn_s += time.perf_counter() - t0
        if self.dist.enabled:  # every rank logs (and keeps in `recent`) all ranks' episodes
            finished = [e for part in self.dist.all_gather(finished) for e in part]
            stops, steps_valid = self.dist.sum([stops, steps_valid])
        if not random_walk:
            self.recent.extend(finished)
        return {
            "episodes": finished,
            "env_s": env_s,
            "act_s": learn_s,
            "stop_frac": stops / max(steps_valid, 1),
        }

    def _goal_targets(self) -> np.ndarray:
        """The privileged goal-head targets [N, 3] for the current observations: the target
        source of each env's episode (read when an episode starts) against its `pose`."""
        first = np.asarray(self.info["is_first"], dtype=bool)
        if getattr(self, "_target_xy", None) is None:
            self._target_xy = np.zeros((self.num_envs, 2), dtype=np.float32)
            first = np.ones(self.num_envs, dtype=bool)
        for i in np.flatnonzero(first):
            ep = self.env.episode(int(i))
            self._target_xy[i] = ep["sources"][ep["target"]]["position"][:2]
        pose = torch.from_numpy(np.asarray(self.obs["pose"], dtype=np.float32))
        return goal_vector(pose, torch.from_numpy(self._target_xy)).numpy()

    def _step_inputs(self, keys, valid: np.ndarray):
        """(obs dict, is_first, valid, on_target) of the current step on the device. CUDA:
        one pinned, non-blocking copy of all of them; CPU: views of the numpy arrays."""
        info = self.info
        if self.staging is not None:
            arrays = {k: info[k] if k in INFO_OBS else self.obs[k] for k in keys}
            arrays["_first"] = np.asarray(info["is_first"], dtype=bool)
            arrays["_valid"] = valid
            arrays["_on_target"] = np.asarray(info["on_target"], dtype=bool)
            d = self.staging(arrays)
            return {k: d[k] for k in keys}, d["_first"], d["_valid"], d["_on_target"]
        x = obs_to_torch(self.obs, info, keys, self.device)
        first = torch.from_numpy(np.asarray(info["is_first"], dtype=bool)).to(self.device)
        on_t = torch.from_numpy(np.asarray(info["on_target"], dtype=bool)).to(self.device)
        return x, first, torch.from_numpy(valid).to(self.device), on_t

    def warmup(self) -> None:
        """The supervised warm-up (`warmup` section, `WarmupConfig`): random-walk rollouts,
        then `warmup.epochs` passes over them training the perception, the GRU and the goal
        and Stop heads on the privileged targets. The actor's moves and the critic get no
        gradient (no loss reads them; the Stop head is the actor's first row). Counts its
        frames; PPO starts after it with a fresh optimiser state. Rank 0 logs one line per
        epoch (`phase: warmup`) to metrics.jsonl."""
        from tqdm import tqdm

        w, ppo = self.cfg.warmup, self.cfg.ppo
        t, n = ppo.rollout_steps, self.num_envs
        main = self.dist.is_main
        quiet = not (self.progress and main)
        t0 = time.perf_counter()
        rollouts = []
        env_s = 0.0
        for _ in tqdm(range(self.warmup_rollouts), desc="warm-up: random walk", disable=quiet):
            st = RolloutStorage(t, n, self.specs, self.agent.hidden_size, self.device)
            env_s += self.collect(st, random_walk=True)["env_s"]
            rollouts.append(st)
        self.frames = self.warmup_rollouts * self.frames_per_update
        collect_s = time.perf_counter() - t0
        opt = torch.optim.Adam(self.ppo.params, lr=w.lr, eps=ppo.adam_eps)
        self.agent.train()
        order_gen = torch.Generator().manual_seed(self.dist.seed(self.cfg.train.seed) + 2)
        for epoch in range(w.epochs):
            t1 = time.perf_counter()
            sums: dict[str, float] = {}
            count = 0
            order = torch.randperm(len(rollouts), generator=order_gen).tolist()
            for i in tqdm(order, desc=f"warm-up: epoch {epoch + 1}/{w.epochs}", disable=quiet):
                for mb in rollouts[i].minibatches(ppo.num_minibatches, self.mb_gen):
                    loss, terms = self.ppo.supervised_losses(mb, w.goal_coef)
                    opt.zero_grad(set_to_none=True)
                    loss.backward()
                    self.dist.average_gradients(self.ppo.params)
                    nn_utils.clip_grad_norm_(self.ppo.params, ppo.max_grad_norm)
                    opt.step()
                    for k, v in terms.items():
                        sums[k] = sums.get(k, 0.0) + v
                    count += 1
            rec = {
                "update": 0,
                "frames": self.frames,
                "phase": "warmup",
                "epoch": epoch + 1,
                **{f"loss/{k}": v / max(count, 1) for k, v in sums.items()},
                "time/epoch_s": time.perf_counter() - t1,
            }
            if epoch == 0:
                rec.update({"time/collect_s": collect_s, "time/env_s": env_s})
            self._log(rec)
        del rollouts
        self.warmed_up = True
        # The PPO's own episodes start from here, with the GRU state of a fresh start.
        self.hidden = self.agent.initial_state(n, self.device)
        if main and self.progress:
            print(
                f"savn: warm-up done: {self.frames} frames in "
                f"{time.perf_counter() - t0:.0f} s (collect {collect_s:.0f} s)"
            )

    def train_update(self) -> dict:
        t0 = time.perf_counter()
        roll = self.collect()
        t1 = time.perf_counter()
        stats = self.ppo.update(self.storage, self.update, self.mb_gen)
        _check_finite_update(self, stats)
        t2 = time.perf_counter()
        self.update += 1
        self.frames += self.frames_per_update
        eps = roll["episodes"]
        times = {
            "time/env_s": roll["env_s"],
            "time/act_s": roll["act_s"],
            "time/update_s": t2 - t1,
            "time/total_s": t2 - t0,
        }
        fps = self.frames_per_update / (t2 - t0)
        if self.dist.enabled:
            # Losses and times: the mean over ranks; frames/s: the sum of the ranks' own.
            w, ks, ts = self.dist.world_size, list(stats), list(times)
            vals = self.dist.sum([*stats.values(), *times.values(), fps / w, self.dist.reduce_s])
            stats = {k: v / w for k, v in zip(ks, vals[: len(ks)], strict=True)}
            times = {k: v / w for k, v in zip(ts, vals[len(ks) : -2], strict=True)}
            fps = vals[-2]
            times["time/allreduce_s"] = vals[-1] / w
        self.dist.take_reduce_s()
        rec = {
            "update": self.update,
            "frames": self.frames,
            **{f"loss/{k}": v for k, v in stats.items()},
            **times,
            "fps": fps,
            "train/stop_frac": roll["stop_frac"],
            "train/episodes": len(eps),
            "torch_threads": self.threads,
        }
        if self.dist.enabled:
            rec["world_size"] = self.dist.world_size
        for k in ("reward", "success", "spl", "sna", "length"):
            if self.recent:
                rec[f"train/{k}"] = float(np.mean([e[k] for e in self.recent]))
        return rec

    # ---------- validation ----------
    def validate(self) -> dict:
        c = self.cfg.train
        if self.eval_env is None:
            self.eval_env = eval_env(
                self.cfg,
                c.eval_split,
                c.eval_episodes,
                c.seed,
                min(self.num_envs, c.eval_episodes),
                self.run_dir / "episodes",
            )
        s = evaluate(
            self.agent,
            self.eval_env,
            c.eval_episodes,
            device=self.device,
            seed=c.seed,
            progress=False,
        )
        return s

    # ---------- the loop ----------
    def _log(self, rec: dict, fname: str = "metrics.jsonl") -> None:
        if not self.dist.is_main:
            return
        with open(self.run_dir / fname, "a") as f:
            f.write(json.dumps(rec) + "\n")
        if self.writer is not None:
            for k, v in rec.items():
                if isinstance(v, int | float) and k not in ("update", "frames"):
                    self.writer.add_scalar(k, v, rec["frames"])

    def run(self, max_updates: int | None = None) -> dict:
        from tqdm import tqdm

        main = self.dist.is_main
        self.writer = None
        if main:
            try:
                from torch.utils.tensorboard import SummaryWriter

                self.writer = SummaryWriter(str(self.run_dir / "tb"))
            except ImportError:  # tensorboard not installed: JSONL only
                pass
        c = self.cfg.train
        target = (
            self.total_updates
            if max_updates is None
            else min(self.total_updates, self.update + max_updates)
        )
        bar = tqdm(
            total=(self.warmup_rollouts + target) * self.frames_per_update,
            initial=self.frames,
            unit="fr",
            unit_scale=True,
            desc=f"train {self.cfg.model.agent}",
            disable=not (self.progress and main),
            dynamic_ncols=True,
        )
        last = {}
        t_start = time.perf_counter()
        limit_s = c.max_minutes * 60.0
        with distributed.StopSignals() as stop:
            try:
                if not self.warmed_up:
                    self.warmup()
                    bar.update(self.frames)
                    if c.eval_every:
                        self._validate_and_keep_best()
                    self.save()
                while self.update < target:
                    # At each update boundary: the time limit or a stop signal on any rank stops
                    # every rank here (one tiny all-reduce under torchrun).
                    over = bool(limit_s) and time.perf_counter() - t_start > limit_s
                    n_over, n_sig = self.dist.sum([over, stop.received is not None])
                    if n_sig:
                        self.stopped_by = stop.name or "a stop signal on another rank"
                        if main:
                            print(
                                f"savn: {self.stopped_by} received: saving a resumable state at "
                                f"update {self.update} and stopping (continue with --resume)"
                            )
                        break
                    if n_over:
                        if main:
                            print(
                                f"savn: train.max_minutes ({c.max_minutes:g}) reached at update "
                                f"{self.update}; stopping"
                            )
                        if c.eval_every and self.update % c.eval_every != 0:
                            self._validate_and_keep_best()
                        break
                    rec = self.train_update()
                    self._log(rec)
                    last = rec
                    bar.update(self.frames_per_update)
                    bar.set_postfix(
                        fps=f"{rec['fps']:.0f}",
                        SR=f"{rec.get('train/success', 0):.2f}",
                        stop=f"{rec['train/stop_frac']:.2f}",
                    )
                    if c.eval_every and (
                        self.update % c.eval_every == 0 or self.update == self.total_updates
                    ):
                        self._validate_and_keep_best()
                    if c.checkpoint_every and self.update % c.checkpoint_every == 0:
                        self.save()
                self.save()
            finally:
                bar.close()
        if self.writer is not None:
            self.writer.close()
        return last

    def _validate_and_keep_best(self) -> None:
        """Rank 0 validates and keeps the best weights; the other ranks go on to the next
        collective and wait there."""
        if not self.dist.is_main:
            return
        t0 = time.perf_counter()
        s = self.validate()
        rec = {
            "update": self.update,
            "frames": self.frames,
            "time/eval_s": time.perf_counter() - t0,
        }
        rec.update({f"val/{k}": v for k, v in s.items()})
        self._log(rec, "eval.jsonl")
        if s["spl"] > self.best_spl:
            self.best_spl = s["spl"]
            save_atomic(self.run_dir / "ckpt" / "best.pt", {**self._policy_payload(), "val": s})


__all__ = ["AgentRunner", "Trainer", "agent_from_checkpoint", "prepare_config"]
