"""Evaluation: every agent (learned or baseline) through one path, each episode of the
evaluation set played exactly once, SR / SPL / SNA with standard errors.

The evaluation set is a dataset sampled deterministically from (config, split, number of
episodes, seed) by the Rust core and written under the run directory; the env plays it in
sequential order (env i plays episodes i, i + N, i + 2N, ...), and each env counts only the
episodes that belong to it, so nothing is played twice whatever N is.

Each per-episode row records what the agent did: `actions`, one digit per action (0 Stop,
1 MoveForward, 2 TurnLeft, 3 TurnRight), and `poses`, the core's pose before each action and
after the last (`num_actions + 1` entries), each `[node, x, y, heading]`: the graph node, its
position in metres and the heading in quarter turns (0 faces +y, each TurnLeft adds 1), read
from the env's state, not replayed; `start` is the first pose as `{node, heading}`.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import torch

from savn.config import Config, env_value, load_config
from savn.fileio import write_jsonl

# Policy inputs (and training targets) that come from the info dict, not the observations.
INFO_OBS = ("classes_present", "on_target", "is_first", "goal")


def obs_to_torch(obs: dict, info: dict, keys, device: torch.device) -> dict:
    """The entries `keys` of an env step (observations, or `classes_present` from the info)
    as tensors on `device`: zero-copy on the CPU; pinned, non-blocking copies on CUDA."""
    out = {}
    for k in keys:
        src = info[k] if k in INFO_OBS else obs[k]
        t = torch.from_numpy(np.ascontiguousarray(src))
        if device.type == "cuda":
            t = t.pin_memory().to(device, non_blocking=True)
        out[k] = t
    return out


class AgentRunner:
    """Steps an agent over a batch of envs: keeps the recurrent state, resets it at episode
    starts (`info["is_first"]`), samples (or takes the argmax of) the policy's actions."""

    def __init__(self, agent, num_envs: int, device, seed: int = 0):
        self.agent = agent
        self.num_envs = num_envs
        self.device = torch.device(device)
        self.generator = torch.Generator(device="cpu").manual_seed(int(seed))
        self.hidden = agent.initial_state(num_envs, self.device) if agent.learned else None
        self.last = None  # PolicyOutput of the last step (learned agents)

    @torch.inference_mode()
    def act(self, obs: dict, info: dict, greedy: bool = False) -> np.ndarray:
        if not self.agent.learned:
            return self.agent.act_numpy(info)
        x = obs_to_torch(obs, info, self.agent.obs_keys(), self.device)
        first = torch.from_numpy(np.asarray(info["is_first"], dtype=bool)).to(self.device)
        out = self.agent(x, self.hidden, first.view(1, -1))
        self.hidden = out.hidden
        self.last = out
        probs = torch.softmax(out.logits.float(), dim=-1).cpu()
        if greedy:
            return probs.argmax(dim=-1).numpy().astype(np.int64)
        return torch.multinomial(probs, 1, generator=self.generator).squeeze(-1).numpy()


_BANK_IDS: dict = {}


def bank_identity(cfg: Config) -> dict:
    """What identifies the configured sound bank's content: its name, classes and a SHA-256 of
    its clips, class ids and clip ids with their unheard splits (computed once per process)."""
    import hashlib
    import json

    from savn.envs import sound_inputs

    key = (cfg.sounds.bank, cfg.sounds.path, cfg.sounds.seed)
    if key not in _BANK_IDS:
        bank = sound_inputs(cfg, "train")[0]
        h = hashlib.sha256()
        h.update(json.dumps([bank.name, list(bank.classes)]).encode())
        h.update(np.ascontiguousarray(bank.class_ids, dtype=np.int64).tobytes())
        h.update(json.dumps([[m.get("id"), m.get("split")] for m in bank.meta]).encode())
        h.update(np.ascontiguousarray(bank.clips).tobytes())
        _BANK_IDS[key] = {
            "name": bank.name,
            "classes": list(bank.classes),
            "sha256": h.hexdigest(),
        }
    return dict(_BANK_IDS[key])


# Env fields that do not change which episodes a dataset holds (sensors, rendering, audio
# tracing, threads, the env's own split and order: the dataset's split is its own argument).
_NOT_EPISODE_FIELDS = ("num_threads", "sensors", "vision", "audio", "split", "episode_order")


def dataset_key(cfg: Config, split: str, episodes: int, seed: int) -> dict:
    """Every input that changes the content of the evaluation set of (config, split,
    episodes, seed): the env section resolved over the core's defaults (scenes, navigation,
    episode rules such as `episode.min_spacing`, ...), the sound bank's identity, its split and
    seed. `hash` is a SHA-256 of the rest."""
    import hashlib
    import json

    from savn.config import default_env
    from savn.resume import _deep_merge

    env = _deep_merge(default_env(), cfg.env)
    for k in _NOT_EPISODE_FIELDS:
        env.pop(k, None)
    key = {
        "split": split,
        "episodes": int(episodes),
        "seed": int(seed),
        "env": env,
        "sounds": {
            "bank": bank_identity(cfg)["sha256"],
            "name": cfg.sounds.bank,
            "split": cfg.sounds.split,
            "seed": cfg.sounds.seed,
        },
    }
    text = json.dumps(key, sort_keys=True, default=str)
    return {**key, "hash": hashlib.sha256(text.encode()).hexdigest()}


def eval_dataset(cfg: Config, split: str, episodes: int, seed: int, out_dir) -> Path:
    """The evaluation dataset of (config, split, episodes, seed), generated once and named by
    the hash of everything that changes its content (`dataset_key`); a cached file is used
    only when its recorded key and its header match, else generated again."""
    import json

    from savn import episodes as datasets
    from savn.fileio import write_json

    key = dataset_key(cfg, split, episodes, seed)
    sources = env_value(cfg, "episode.num_sources")
    name = f"{split}-{episodes}x{sources}-seed{seed}-{key['hash'][:16]}.json.gz"
    path = Path(out_dir) / name
    side = path.with_name(name + ".key.json")
    if path.is_file():
        why = None
        try:
            recorded = json.loads(side.read_text())
        except (OSError, json.JSONDecodeError):
            recorded = None
        if recorded != json.loads(json.dumps(key, default=str)):
            why = f"its key file {side.name} is missing or differs"
        else:
            try:
                head = datasets.load(path)
                got = {
                    "split": head.get("split"),
                    "num_sources": head.get("num_sources"),
                    "sound_bank": head.get("sound_bank"),
                    "sound_split": head.get("sound_split"),
                    "seed": head.get("seed"),
                    "min_spacing": head.get("min_spacing"),
                    "episodes": len(head.get("episodes", [])),
                }
                want = {
                    "split": split,
                    "num_sources": sources,
                    "sound_bank": bank_identity(cfg)["name"],
                    "sound_split": cfg.sounds.split,
                    "seed": seed,
                    "min_spacing": env_value(cfg, "episode.min_spacing"),
                    "episodes": episodes,
                }
                bad = [f"{k} {got[k]!r} (want {want[k]!r})" for k in want if got[k] != want[k]]
                if bad:
                    why = "its header says " + ", ".join(bad)
            except Exception as e:  # a damaged cache: named, then replaced
                why = f"it cannot be read ({e})"
        if why is None:
            return path
        print(f"savn: note: evaluation set {path}: {why}; generating it again")
    datasets.generate(cfg, split, episodes, seed, path)
    write_json(side, key)
    return path


def eval_env(cfg: Config, split: str, episodes: int, seed: int, num_envs: int, data_dir):
    """A vector env over the evaluation set, in sequential order."""
    from savn.envs import make_vector_env

    path = eval_dataset(cfg, split, episodes, seed, data_dir)
    d = cfg.to_dict()
    d["env"] = {**d["env"], "split": split, "episode_order": "sequential"}
    return make_vector_env(load_config(d), num_envs=min(num_envs, episodes), episodes=str(path))


def _summary(rows: list[dict]) -> dict:
    s: dict = {"episodes": len(rows)}
    for k in ("success", "spl", "sna", "path_length", "num_actions", "collisions"):
        v = np.array([r[k] for r in rows], dtype=np.float64)
        s[k] = float(v.mean()) if len(v) else 0.0
        s[f"{k}_se"] = float(v.std(ddof=1) / math.sqrt(len(v))) if len(v) > 1 else 0.0
    return s


class PoseRecorder:
    """The core's pose of every env, read from its resumable state (`get_state()`: a few
    microseconds a step) with each scene's node positions: `[node, x, y, heading]`."""

    def __init__(self, env):
        self.env = env
        self.positions = [
            np.asarray(s.graph()["positions"], dtype=np.float64) for s in env.scenes()
        ]

    def poses(self) -> list[list]:
        import json

        out = []
        for e in json.loads(self.env.get_state())["envs"]:
            st = e["env"]
            node, heading = int(st["pose"]["node"]), int(st["pose"]["heading"])
            x, y = self.positions[int(st["scene_index"])][node][:2]
            out.append([node, round(float(x), 4), round(float(y), 4), heading])
        return out


def evaluate(
    agent,
    env,
    episodes: int,
    *,
    device="cpu",
    seed: int = 0,
    greedy: bool = False,
    progress: bool = True,
    jsonl=None,
    on_step=None,
) -> dict:
    """Plays each of the first `episodes` episodes of `env`'s sequential dataset once.
    Returns the summary (means and standard errors); writes one JSON line per episode to
    `jsonl` (a path) when given, with its actions and poses (module docstring).
    `on_step(obs, info, actions, runner)` is called each step."""
    from tqdm import tqdm

    n = env.num_envs
    quota = [len(range(i, episodes, n)) for i in range(n)]
    done_count = [0] * n
    runner = AgentRunner(agent, n, device, seed)
    if agent.learned:
        agent.eval()
    obs, info = env.reset(seed=seed)
    starts: list[dict | None] = [None] * n
    acts: list[list[int]] = [[] for _ in range(n)]
    poses: list[list[list]] = [[] for _ in range(n)]
    rec = PoseRecorder(env)
    now = rec.poses()
    rows: list[dict] = []
    bar = tqdm(total=episodes, desc="eval", unit="ep", disable=not progress, leave=False)
    while len(rows) < episodes:
        for i in np.flatnonzero(info["is_first"]):
            if done_count[i] < quota[i]:
                ep = env.episode(int(i))
                starts[i] = {
                    "episode_id": ep["episode_id"],
                    "scene_id": ep["scene_id"],
                    "geodesic_distance": ep["geodesic_distance"],
                    "optimal_actions": ep["optimal_actions"],
                    "num_sources": len(ep["sources"]),
                    "target_class": int(info["target_class"][i]),
                    "start": {"node": now[i][0], "heading": now[i][3]},
                }
                acts[i], poses[i] = [], [now[i]]
            else:
                starts[i] = None
        actions = runner.act(obs, info, greedy)
        if on_step is not None:
            on_step(obs, info, actions, runner)
        obs, _, term, trunc, info = env.step(actions)
        # After a step an ended episode keeps its final pose until the next step resets it.
        now = rec.poses()
        for i in range(n):
            if starts[i] is not None:
                acts[i].append(int(actions[i]))
                poses[i].append(now[i])
        for i in np.flatnonzero(term | trunc):
            if starts[i] is None:
                continue
            row = dict(starts[i])
            for k in ("success", "spl", "sna", "path_length"):
                row[k] = float(info[k][i])
            row["num_actions"] = int(info["num_actions"][i])
            row["collisions"] = int(info["collisions"][i])
            row["stopped"] = bool(term[i])
            row["actions"] = "".join(map(str, acts[i]))
            row["poses"] = poses[i]
            rows.append(row)
            done_count[i] += 1
            starts[i] = None
            bar.update(1)
    bar.close()
    rows.sort(key=lambda r: r["episode_id"])
    if jsonl is not None:
        write_jsonl(jsonl, rows)
    return _summary(rows)
