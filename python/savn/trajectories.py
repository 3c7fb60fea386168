"""What an agent did on each evaluation episode: `savn.evaluate.evaluate` records, per JSONL
row, the action string (one digit per action, 0 Stop 1 MoveForward 2 TurnLeft 3 TurnRight), the
start pose and the core's poses; `evaluate_recorded` adds `same_room` (the target lies in the
start room). `replay` follows the core's movement rule (MoveForward along the graph edge the
agent faces, else a collision in place; turns change the heading by 90 degrees): it gives the
poses of rows recorded before poses were, and the tests check it against the recorded poses
and the env's own path length and collision count.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

DIRS = {(0, 1): 0, (-1, 0): 1, (0, -1): 2, (1, 0): 3}  # heading 0 faces +y; left adds 1


class Navigator:
    """The scene's graph as a (node, heading) -> node table for MoveForward."""

    def __init__(self, scene):
        g = scene.graph()
        self.scene = scene
        self.positions = np.asarray(g["positions"], dtype=np.float64)
        self.grid = float(g.get("grid_size", 0.5))
        self.forward: dict[tuple[int, int], int] = {}
        for a, b in np.asarray(g["edges"]).tolist():
            d = np.sign(np.round(self.positions[b] - self.positions[a], 6)).astype(int)
            h = DIRS.get((int(d[0]), int(d[1])))
            if h is None:
                continue
            self.forward[(a, h)] = b
            self.forward[(b, (h + 2) % 4)] = a

    def step(self, node: int, heading: int, action: int) -> tuple[int, int, bool]:
        """(node, heading, collided) after one action."""
        if action == 1:
            nxt = self.forward.get((node, heading))
            return (node, heading, True) if nxt is None else (nxt, heading, False)
        if action == 2:
            return node, (heading + 1) % 4, False
        if action == 3:
            return node, (heading + 3) % 4, False
        return node, heading, False

    def replay(self, node: int, heading: int, actions) -> dict:
        """States (node, heading) before each action and after the last, collisions, path
        length in metres."""
        states = [(int(node), int(heading))]
        collisions, length = 0, 0.0
        for a in actions:
            node, heading, hit = self.step(node, heading, int(a))
            collisions += hit
            if int(a) == 1 and not hit:
                length += self.grid
            states.append((node, heading))
        return {"states": states, "collisions": collisions, "path_length": length}


def scenes_by_id(env_cfg: dict, split: str) -> dict:
    from savn import _sim

    return {s.id: s for s in _sim.scene_set(json.dumps(env_cfg), split)}


def room_index(scene_json: dict, xy) -> int | None:
    """The room (index into `rooms` of `Scene.to_json()`) whose rectangle holds `xy`; a point
    outside every rectangle (a doorway) gets the nearest room."""
    rooms = scene_json.get("rooms", [])
    if not rooms:
        return None
    best, best_d = None, float("inf")
    for i, r in enumerate(rooms):
        (x0, y0), (x1, y1) = r["min"], r["max"]
        dx = max(x0 - xy[0], 0.0, xy[0] - x1)
        dy = max(y0 - xy[1], 0.0, xy[1] - y1)
        d = dx * dx + dy * dy
        if d == 0.0:
            return i
        if d < best_d:
            best, best_d = i, d
    return best


def same_room(scene, episode: dict, scene_json: dict | None = None) -> bool:
    sj = scene_json if scene_json is not None else json.loads(scene.to_json())
    pos = scene.graph()["positions"]
    start = pos[episode["start"]["node"]]
    tgt = episode["sources"][episode["target"]]["position"]
    return room_index(sj, start) == room_index(sj, tgt[:2])


def load_dataset(path) -> dict:
    from savn import _sim

    return json.loads(_sim.load_dataset_json(str(path)))


def evaluate_recorded(
    agent,
    cfg,
    split: str,
    episodes: int,
    seed: int,
    num_envs: int,
    data_dir,
    jsonl,
    *,
    device="cpu",
    greedy: bool = False,
    progress: bool = True,
) -> dict:
    """`evaluate` on the (config, split, episodes, seed) evaluation set (whose rows hold each
    episode's actions and poses), with each JSONL row extended by `same_room`. Returns the
    summary plus `dataset` (the evaluation set's path) and `env`."""
    from savn.evaluate import eval_dataset, eval_env, evaluate
    from savn.fileio import write_jsonl

    path = eval_dataset(cfg, split, episodes, seed, data_dir)
    env = eval_env(cfg, split, episodes, seed, num_envs, data_dir)
    jsonl = Path(jsonl)
    summary = evaluate(
        agent,
        env,
        episodes,
        device=device,
        seed=seed,
        greedy=greedy,
        progress=progress,
        jsonl=jsonl,
    )
    env.close()
    eps = {int(e["episode_id"]): e for e in load_dataset(path)["episodes"]}
    scenes = scenes_by_id(cfg.env, split)
    sj = {k: json.loads(s.to_json()) for k, s in scenes.items()}
    rows = [json.loads(line) for line in jsonl.read_text().splitlines() if line.strip()]
    for r in rows:
        ep = eps[int(r["episode_id"])]
        r["same_room"] = bool(same_room(scenes[ep["scene_id"]], ep, sj[ep["scene_id"]]))
    write_jsonl(jsonl, rows)
    summary["dataset"] = str(path)
    summary["env"] = cfg.env
    return summary
