"""The first hour (issue 32): what a newcomer runs works on any evaluation, and what it prints
and refuses names the thing at fault."""

import json
from pathlib import Path

import numpy as np
import pytest
import yaml
from conftest import tiny_train
from savn.cli import main

# A tiny run: two single-room train scenes, a 2-scene test split, 40-step episodes (so some
# random episodes time out and some succeed), cheap acoustics.
TINY = tiny_train(eval={"num_envs": 2, "split": "test", "episodes": 6})
TINY["env"]["scenes"] = {"train": 2, "val": 1, "test": 2, "kinds": ["room"]}
TINY["env"]["max_steps"] = 40


@pytest.fixture(scope="module")
def evaluated(tmp_path_factory):
    """A trained tiny agent and the random-with-perfect-stop baseline, each through
    `savn eval` on the same 6 test episodes: (tmp folder, the two summary paths)."""
    d = tmp_path_factory.mktemp("newcomer")
    cfg = d / "tiny.yaml"
    cfg.write_text(yaml.safe_dump({**TINY, "run_dir": str(d / "runs")}))
    run = d / "run"
    assert main(["train", "--config", str(cfg), "--run-dir", str(run), "--no-progress"]) == 0
    agent_json = d / "agent.json"
    argv = ["eval", "--checkpoint", str(run), "--no-progress", "--json", str(agent_json)]
    assert main(argv) == 0
    base_json = d / "eval" / "random.json"
    argv = ["eval", "--agent", "random-perfect-stop", "--config", str(cfg), "--no-progress"]
    assert main([*argv, "--json", str(base_json)]) == 0
    return d, agent_json, base_json


def _rows(summary: Path) -> list[dict]:
    return [json.loads(x) for x in summary.with_suffix(".jsonl").read_text().splitlines()]


# ---------- A: `savn eval` records actions and poses ----------


def test_eval_rows_hold_the_core_poses_one_action_apart(evaluated):
    from savn.trajectories import DIRS, Navigator, load_dataset, scenes_by_id
    from savn.viz.trajectory import EvalRun

    _, agent_json, base_json = evaluated
    for summary in (agent_json, base_json):
        run = EvalRun(summary)
        eps = run.episodes()
        scenes = scenes_by_id(run.env, "test")
        assert load_dataset(run.dataset)["episodes"]  # the recorded set is the played one
        rows = _rows(summary)
        assert len(rows) == 6
        moved = 0
        for r in rows:
            ep = eps[r["episode_id"]]
            scene = scenes[ep["scene_id"]]
            nav = Navigator(scene)
            pos = np.asarray(scene.graph()["positions"])
            acts = [int(c) for c in r["actions"]]
            poses = r["poses"]
            assert len(acts) == r["num_actions"] and len(poses) == len(acts) + 1
            # The first pose is the dataset's start, each [node, x, y, heading] is on the
            # graph (positions rounded to 0.1 mm when written).
            assert [poses[0][0], poses[0][3]] == [ep["start"]["node"], ep["start"]["heading"]]
            for node, x, y, heading in poses:
                assert np.allclose([x, y], pos[node][:2], atol=1e-4) and heading in range(4)
            # Consecutive poses differ by exactly one action's effect under the core's rule;
            # the collisions and path length the env reported follow.
            hits, length = 0, 0.0
            for a, p, q in zip(acts, poses[:-1], poses[1:], strict=True):
                node, heading, hit = nav.step(p[0], p[3], a)
                assert (q[0], q[3]) == (node, heading), (r["episode_id"], a, p, q)
                if a == 1 and not hit:
                    step = np.subtract(q[1:3], p[1:3])
                    assert DIRS[tuple(np.sign(np.round(step, 3)).astype(int))] == p[3]
                    length += float(np.hypot(*step))
                hits += hit
            moved += length > 0
            assert hits == r["collisions"]
            assert length == pytest.approx(r["path_length"], abs=1e-3)
            if r["stopped"]:
                assert acts[-1] == 0 and 0 not in acts[:-1]
            else:
                assert r["num_actions"] == TINY["env"]["max_steps"] and 0 not in acts
            if r["success"]:
                assert poses[-1][0] == ep["sources"][ep["target"]]["node"]
        assert moved > 0  # the check above compared real moves, not only turns


def test_viz_trajectory_and_failures_work_on_savn_eval_output(evaluated):
    import matplotlib.image as mpimg

    d, agent_json, base_json = evaluated
    rows = _rows(base_json)
    eid = rows[0]["episode_id"]
    png = d / "traj.png"
    argv = ["viz", "trajectory", "--runs", str(agent_json), str(base_json)]
    assert main([*argv, "--episode", str(eid), "--out", str(png)]) == 0
    img = mpimg.imread(png)
    # A drawn map, not a blank canvas: many distinct colours.
    assert img.shape[0] > 300 and len(np.unique(img.reshape(-1, img.shape[-1]), axis=0)) > 50
    fpng, fjson = d / "fail.png", d / "fail.json"
    argv = ["viz", "failures", str(base_json), "--out", str(fpng), "--json", str(fjson)]
    assert main(argv) == 0
    res = json.loads(fjson.read_text())
    fails = sum(1 for r in rows if not r["success"])
    assert res["episodes"] == 6 and res["failures"] == fails
    assert sum(res["counts"].values()) == fails
    assert mpimg.imread(fpng).shape[0] > 300
