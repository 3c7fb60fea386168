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


# ---------- B: small things a newcomer trips on ----------


def test_find_takes_an_id_or_an_index_and_refuses_an_ambiguous_number():
    from savn import ConfigError
    from savn.episodes import find

    # As generated: id = scene << 32 | index, so where both exist they agree.
    eps = [{"episode_id": (k % 2) << 32 | k} for k in range(4)]
    assert find(eps, 2) == (2, eps[2])  # index 2 and id 2 name one episode
    assert find(eps, 3) == (3, eps[3])  # no id 3: the index
    assert find(eps, 2**32 + 3) == (3, eps[3])  # the id of index 3
    with pytest.raises(ConfigError, match=r"--episode 9: no such episode index or id"):
        find(eps, 9)
    # A hand-made order where 0 is one episode's id and another's index.
    odd = [{"episode_id": 5}, {"episode_id": 0}]
    with pytest.raises(ConfigError, match=r"ambiguous.*episode 1 \(id 0\).*episode 0 \(id 5\)"):
        find(odd, 0)


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    """The tiny config and a 4-episode test dataset over its 2 test scenes."""
    d = tmp_path_factory.mktemp("dataset")
    cfg = d / "tiny.yaml"
    cfg.write_text(yaml.safe_dump({**TINY, "run_dir": str(d / "runs")}))
    out = d / "test.json.gz"
    argv = ["episodes", "generate", "--config", str(cfg), "--split", "test", "--num", "4"]
    assert main([*argv, "--out", str(out)]) == 0
    return cfg, out


def test_episodes_show_prints_index_and_id_and_takes_either(dataset, capsys):
    from savn.episodes import load

    _, ds = dataset
    eps = load(ds)["episodes"]
    capsys.readouterr()
    assert main(["episodes", "show", str(ds), "--index", "3"]) == 0
    by_index = capsys.readouterr().out
    # Episode 3 of a 2-scene set is on the second scene: id 1 << 32 | 3.
    assert eps[3]["scene_id"] != eps[0]["scene_id"]
    assert f"episode 3 (id {2**32 + 3}) in {eps[3]['scene_id']}" in by_index
    assert main(["episodes", "show", str(ds), "--episode", str(2**32 + 3)]) == 0
    assert capsys.readouterr().out == by_index
    assert main(["episodes", "show", str(ds), "--episode", "3"]) == 0
    assert capsys.readouterr().out == by_index


def test_viz_scene_refuses_a_scene_the_episode_is_not_on(dataset, capsys, tmp_path):
    from savn.episodes import load

    cfg, ds = dataset
    eps = load(ds)["episodes"]
    base = ["viz", "scene", "--config", str(cfg), "--split", "test", "--dataset", str(ds)]
    png = tmp_path / "s.png"
    capsys.readouterr()
    assert main([*base, "--scene", "0", "--episode", "3", "--out", str(png)]) == 1
    err = capsys.readouterr().err
    assert f"--scene 0 ({eps[0]['scene_id']})" in err
    assert f"is on scene 1 ({eps[3]['scene_id']})" in err
    assert f"episode 3 (id {2**32 + 3})" in err and not png.exists()
    # Without --scene the episode's own scene is drawn.
    assert main([*base, "--episode", "3", "--out", str(png)]) == 0
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_reproduce_help_names_eval_split(capsys):
    with pytest.raises(SystemExit):
        main(["reproduce", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    assert "eval.split" in text and "on the test split" not in text


def test_table_paper_says_what_differs_from_the_report(evaluated, capsys):
    d, agent_json, base_json = evaluated
    capsys.readouterr()
    assert main(["table", str(agent_json), str(base_json), "--paper"]) == 0
    out = capsys.readouterr().out
    head, _, table = out.partition("| agent")
    assert head.startswith("What differs from the report")
    assert "scenes: procedural (seed 0; 2/1/2 scenes, kinds room); the report: Replica" in head
    assert "sounds: synth (savn's embedded synthetic bank); the report: ESC-50" in head
    assert f"budget: avnav-label {TINY['train']['frames']} training frames" in head
    assert "evaluation: test split, 6 episodes; the report: test split, 1000" in head
    assert "step limit: 40; the report: 500" in head
    assert "(5.3)" in table  # the report's numbers are still there
    # Without --paper: the table alone.
    assert main(["table", str(agent_json), str(base_json)]) == 0
    assert capsys.readouterr().out.startswith("| agent")


def test_errors_suggest_the_key_list_the_configs_and_name_the_flag(capsys, tmp_path):
    import torch
    from savn import ConfigError
    from savn.config import load_config

    with pytest.raises(ConfigError, match=r"`train\.frams`: unknown key \(did you mean `frames`"):
        load_config(None, ["train.frams=80"])
    with pytest.raises(ConfigError, match=r"num_sourcez`: unknown key \(did you mean `num_sou"):
        load_config(None, ["env.episode.num_sourcez=3"])
    with pytest.raises(ConfigError, match=r"`trian`: unknown key \(did you mean `train`"):
        load_config({"trian": {}})
    # Nothing near: no suggestion.
    with pytest.raises(ConfigError) as e:
        load_config(None, ["train.zzzzzz=1"])
    assert "did you mean" not in str(e.value)
    with pytest.raises(FileNotFoundError) as e:
        load_config(str(tmp_path / "quickstrat.yaml"))
    assert "quickstrat.yaml: not found" in str(e.value)
    for name in ("quickstart.yaml", "sanity.yaml", "report.yaml"):
        assert f"configs/{name}" in str(e.value)
    if not torch.cuda.is_available():
        capsys.readouterr()
        argv = ["eval", "--agent", "random-perfect-stop", "--device", "cuda", "--no-progress"]
        assert main([*argv, "--json", str(tmp_path / "x.json")]) == 1
        err = capsys.readouterr().err
        assert "--device cuda: CUDA is not available" in err and "train.device" not in err
    capsys.readouterr()
    assert main(["eval", "--agent", "random-perfect-stop", "--device", "gpu"]) == 1
    assert "--device 'gpu': expected auto, cpu or cuda[:N]" in capsys.readouterr().err
