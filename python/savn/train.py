"""`savn train`: one run directory per run, the one PPO for every learned agent.

run_dir/
  config.yaml        the resolved config (what ran)
  metrics.jsonl      one JSON line per update (losses, episode stats, frames/s, env vs learner)
  eval.jsonl         one line per validation
  tb/                TensorBoard events (the same scalars)
  ckpt/latest.pt     resumable state (model, optimiser, counters, RNGs, the env's state,
                     the current observation and GRU state); ckpt/previous.pt the one before
  ckpt/best.pt       the weights with the best validation SPL
"""

from __future__ import annotations

import json
import math
import os
import random
import time
from collections import deque
from pathlib import Path

import numpy as np
import torch

from savn import ConfigError
from savn.config import Config, env_value, load_config
from savn.evaluate import AgentRunner, eval_env, evaluate, obs_to_torch
from savn.fileio import write_text_atomic
from savn.models import LEARNED, build_agent, check_agent, required_sensors
from savn.models.policy import GOAL_DIM, goal_vector
from savn.rl.checkpoint import CheckpointError, load_checkpoint, save_atomic
from savn.rl.ppo import PPO
from savn.rl.storage import RolloutStorage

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


def set_env_threads(cfg: Config) -> None:
    """The env's rayon pool: every core this process may use (env and policy take turns
    within a step, so they do not compete), unless `train.env_threads` or
    `env.num_threads` says otherwise."""
    if "num_threads" not in cfg.env:
        cfg.env["num_threads"] = cfg.train.env_threads or available_cores()


def measure_torch_threads(agent, storage, device, reps: int = 2) -> tuple[int, dict]:
    """Chooses torch's intra-op thread count by timing one forward + backward of a PPO
    minibatch at each candidate count (1, 2, 4, ... up to the cores). On an idle 2-core VM
    two threads won; with a second busy process on the machine one thread ran 2-3x faster
    (small GEMMs whose threads wait on a busy core), so this is measured, not assumed."""
    cores = available_cores()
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
    return agent, cfg


class Trainer:
    def __init__(
        self,
        cfg: Config,
        run_dir,
        resume: bool = False,
        progress: bool = True,
        frames: int | None = None,
    ):
        """`cfg`: the run's config (ignored on `resume`, which continues the run directory's
        own config; `frames` then extends or shortens its budget)."""
        self.run_dir = Path(run_dir)
        self.progress = progress
        ckdir = self.run_dir / "ckpt"
        state = None
        if resume:
            state = self._load_resume(ckdir)
            cfg = load_config(state["config"], ())
            if frames is not None:
                cfg.train.frames = int(frames)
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
        self.device = resolve_device(cfg.train.device)
        set_env_threads(cfg)
        try:
            torch.set_num_interop_threads(1)  # nothing runs beside a forward pass
        except RuntimeError:  # already set in this process
            pass
        torch.manual_seed(cfg.train.seed)
        np.random.seed(cfg.train.seed)
        random.seed(cfg.train.seed)
        from savn.envs import make_vector_env

        self.env = make_vector_env(cfg, num_envs=cfg.train.num_envs)
        self.num_envs = self.env.num_envs
        self.shapes = obs_shapes(self.env)
        self.agent = build_agent(
            cfg.model.agent, cfg.model, self.shapes, len(self.env.classes), seed=cfg.train.seed
        ).to(self.device)
        t, n = cfg.ppo.rollout_steps, self.num_envs
        self.frames_per_update = t * n
        self.total_updates = math.ceil(cfg.train.frames / self.frames_per_update)
        self.ppo = PPO(self.agent, cfg.ppo, self.total_updates)
        specs = {}
        for k in self.agent.train_keys():
            if k == "goal":
                specs[k] = ((GOAL_DIM,), torch.float32)
            elif k == "classes_present":
                specs[k] = ((len(self.env.classes),), torch.float32)
            elif k == "target_class":
                specs[k] = ((), torch.long)
            else:
                sp = self.env.single_observation_space[k]
                specs[k] = (tuple(sp.shape), getattr(torch, np.dtype(sp.dtype).name))
        self.storage = RolloutStorage(t, n, specs, self.agent.hidden_size, self.device)
        self.sample_gen = torch.Generator().manual_seed(cfg.train.seed)
        self.mb_gen = torch.Generator().manual_seed(cfg.train.seed + 1)
        self.update = 0
        self.frames = 0
        self.best_spl = -1.0
        self.recent = deque(maxlen=100)
        self.ep_return = np.zeros(n, dtype=np.float64)
        self.eval_env = None
        if state is not None:
            self._restore(state)
        else:
            self.run_dir.mkdir(parents=True, exist_ok=True)
            write_text_atomic(self.run_dir / "config.yaml", cfg.to_yaml())
            self.obs, self.info = self.env.reset(seed=cfg.train.seed)
            self.hidden = self.agent.initial_state(n, self.device)
            self.prev_done = np.zeros(n, dtype=bool)
        self.writer = None
        if cfg.train.torch_threads:
            torch.set_num_threads(cfg.train.torch_threads)
            self.threads, self.thread_times = cfg.train.torch_threads, {}
        else:
            self.threads, self.thread_times = measure_torch_threads(
                self.agent, self.storage, self.device
            )

    # ---------- checkpoints ----------
    def _load_resume(self, ckdir: Path) -> dict:
        errors = []
        for name in ("latest.pt", "previous.pt"):
            p = ckdir / name
            if not p.exists():
                continue
            try:
                ck = load_checkpoint(p)
                if ck.get("kind") != "savn-train-state":
                    raise CheckpointError(f"checkpoint {p}: not a training state")
                if errors:
                    print(f"savn: warning: {errors[-1]}; resuming from {p}")
                return ck
            except CheckpointError as e:
                errors.append(str(e))
        if errors:
            raise CheckpointError("; ".join(errors) + " (no good checkpoint to resume from)")
        raise FileNotFoundError(
            f"run directory {ckdir.parent}: nothing to resume (no ckpt/latest.pt)"
        )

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
            "extractor_meta": ext.meta() if ext is not None else None,
            "model": self.agent.state_dict(),
            "update": self.update,
            "frames": self.frames,
        }

    def save(self) -> Path:
        ckdir = self.run_dir / "ckpt"
        latest = ckdir / "latest.pt"
        state = {
            **self._policy_payload(),
            "kind": "savn-train-state",
            "optimizer": self.ppo.optimizer.state_dict(),
            "best_spl": self.best_spl,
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
            "recent": list(self.recent),
        }
        if latest.exists():
            os.replace(latest, ckdir / "previous.pt")
        save_atomic(latest, state)
        return latest

    def _restore(self, st: dict) -> None:
        try:
            self.agent.load_state_dict(st["model"])
            self.ppo.optimizer.load_state_dict(st["optimizer"])
            self.env.set_state(st["env_state"])
        except (RuntimeError, ValueError, KeyError) as e:
            raise CheckpointError(
                f"run directory {self.run_dir}: the checkpoint does not fit this run: {e}"
            ) from None
        self.update, self.frames, self.best_spl = st["update"], st["frames"], st["best_spl"]
        self.sample_gen.set_state(st["sample_gen"])
        self.mb_gen.set_state(st["mb_gen"])
        torch.set_rng_state(st["torch_rng"])
        np.random.set_state(st["numpy_rng"])
        random.setstate(st["python_rng"])
        self.obs, self.info = dict(st["obs"]), dict(st["info"])
        self.hidden = st["hidden"].to(self.device)
        self.prev_done = st["prev_done"].copy()
        self.ep_return = st["ep_return"].copy()
        self.recent = deque(st["recent"], maxlen=100)

    # ---------- one update ----------
    def collect(self) -> dict:
        agent, st, n = self.agent, self.storage, self.num_envs
        keys = agent.train_keys()
        env_s = learn_s = 0.0
        st.h0.copy_(self.hidden)
        finished, stops, steps_valid = [], 0, 0
        agent.eval()
        for t in range(st.steps):
            t0 = time.perf_counter()
            if "goal" in keys:
                self.info["goal"] = self._goal_targets()
            x = obs_to_torch(self.obs, self.info, keys, self.device)
            first = torch.from_numpy(np.asarray(self.info["is_first"], dtype=bool)).to(self.device)
            valid = ~self.prev_done
            on_t = np.asarray(self.info["on_target"], dtype=bool)
            st.insert_obs(
                t,
                x,
                first,
                torch.from_numpy(valid).to(self.device),
                torch.from_numpy(on_t).to(self.device),
            )
            with torch.inference_mode():
                out = agent(x, self.hidden, first.view(1, n))
                logp_all = torch.log_softmax(out.logits.float(), dim=-1)
                action = torch.multinomial(logp_all.exp().cpu(), 1, generator=self.sample_gen)
                logp = logp_all.gather(1, action.to(self.device)).squeeze(1)
            self.hidden = out.hidden
            a = action.squeeze(1).numpy()
            t1 = time.perf_counter()
            obs, reward, term, trunc, info = self.env.step(a)
            t2 = time.perf_counter()
            st.insert_step(
                t,
                action.squeeze(1).to(self.device),
                logp,
                out.value.float(),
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
        with torch.inference_mode():
            x = obs_to_torch(self.obs, self.info, keys, self.device)
            first = torch.from_numpy(np.asarray(self.info["is_first"], dtype=bool)).to(self.device)
            last_value = agent(x, self.hidden, first.view(1, n)).value.float()
        st.compute_returns(last_value.clone(), self.cfg.ppo.gamma, self.cfg.ppo.gae_lambda)
        learn_s += time.perf_counter() - t0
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

    def train_update(self) -> dict:
        t0 = time.perf_counter()
        roll = self.collect()
        t1 = time.perf_counter()
        stats = self.ppo.update(self.storage, self.update, self.mb_gen)
        t2 = time.perf_counter()
        self.update += 1
        self.frames += self.frames_per_update
        eps = roll["episodes"]
        rec = {
            "update": self.update,
            "frames": self.frames,
            **{f"loss/{k}": v for k, v in stats.items()},
            "time/env_s": roll["env_s"],
            "time/act_s": roll["act_s"],
            "time/update_s": t2 - t1,
            "time/total_s": t2 - t0,
            "fps": self.frames_per_update / (t2 - t0),
            "train/stop_frac": roll["stop_frac"],
            "train/episodes": len(eps),
            "torch_threads": self.threads,
        }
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
        with open(self.run_dir / fname, "a") as f:
            f.write(json.dumps(rec) + "\n")
        if self.writer is not None:
            for k, v in rec.items():
                if isinstance(v, int | float) and k not in ("update", "frames"):
                    self.writer.add_scalar(k, v, rec["frames"])

    def run(self, max_updates: int | None = None) -> dict:
        from tqdm import tqdm

        try:
            from torch.utils.tensorboard import SummaryWriter

            self.writer = SummaryWriter(str(self.run_dir / "tb"))
        except ImportError:  # tensorboard not installed: JSONL only
            self.writer = None
        c = self.cfg.train
        target = (
            self.total_updates
            if max_updates is None
            else min(self.total_updates, self.update + max_updates)
        )
        bar = tqdm(
            total=target * self.frames_per_update,
            initial=self.frames,
            unit="fr",
            unit_scale=True,
            desc=f"train {self.cfg.model.agent}",
            disable=not self.progress,
            dynamic_ncols=True,
        )
        last = {}
        t_start = time.perf_counter()
        limit_s = c.max_minutes * 60.0
        try:
            while self.update < target:
                if limit_s and time.perf_counter() - t_start > limit_s:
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
        finally:
            bar.close()
        self.save()
        if self.writer is not None:
            self.writer.close()
        return last

    def _validate_and_keep_best(self) -> None:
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
