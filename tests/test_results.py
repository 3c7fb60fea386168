"""Results (#11): metrics on hand-built episodes, the perfect-stop baselines against their own
Monte-Carlo, Table I from fixture summaries, `savn reproduce` end to end (and a second call
redoing nothing), and each picture command writing an image of the expected size."""

from __future__ import annotations

import json
from collections import deque

import numpy as np
import pytest
import savn
from conftest import tiny_train
from savn.config import load_config
from savn.trajectories import Navigator

# Single rooms, the pose sensor only (navigation, no rendering): metrics and baselines.
NAV = {
    "env": {
        "scenes": {"train": 2, "val": 1, "test": 2, "kinds": ["room"]},
        "episode": {"num_sources": 2},
        "sensors": ["pose"],
        "num_threads": 1,
    }
}

# The tiny training settings of tests/conftest.py, with one PPO epoch, no frame budget (the
# reproduce tests pass --frames), test-split evaluation and a tiny extractor.
TINY = tiny_train(
    ppo={"epochs": 1},
    eval={"num_envs": 2, "split": "test"},
    extractor={
        "train_examples": 16,
        "val_examples": 8,
        "epochs": 1,
        "batch_size": 8,
        "base_channels": 8,
        "num_sources": [2],
    },
)
del TINY["train"]["frames"]


# ---------- hand-built episodes ----------


def _turns(heading: int, want: int) -> list[int]:
    left = (want - heading) % 4
    return {0: [], 1: [2], 2: [2, 2], 3: [3]}[left]


def along(nav: Navigator, node: int, heading: int, path: list[int]):
    """Actions that follow the node path `path` (starting at `node`), turning as needed;
    returns (actions, node, heading)."""
    acts = []
    for nxt in path:
        want = next(h for h in range(4) if nav.forward.get((node, h)) == nxt)
        acts += _turns(heading, want)
        heading = want
        acts.append(1)
        node = nxt
    return acts, node, heading


def optimal_actions(nav: Navigator, node: int, heading: int, goal: int) -> list[int]:
    """A shortest action sequence in (node, heading) space to `goal`, then Stop (BFS)."""
    start = (node, heading)
    prev = {start: None}
    q = deque([start])
    while q:
        s = q.popleft()
        if s[0] == goal:
            acts = []
            while prev[s] is not None:
                s, a = prev[s]
                acts.append(a)
            return acts[::-1] + [0]
        for a in (1, 2, 3):
            n, h, hit = nav.step(s[0], s[1], a)
            if not hit and (n, h) not in prev:
                prev[(n, h)] = (s, a)
                q.append((n, h))
    raise AssertionError("goal unreachable")


def play(env, actions):
    for i, a in enumerate(actions):
        _, _, term, trunc, info = env.step(a)
        if term or trunc:
            assert i == len(actions) - 1, "episode ended early"
            return info, term
    raise AssertionError("episode did not end")


def episode_setup(env, seed):
    env.reset(seed=seed)
    ep = env.episode()
    nav = Navigator(env.scene())
    goal = ep["sources"][ep["target"]]["node"]
    return ep, nav, goal


def test_shortest_path_scores_spl_one_and_sna_one():
    env = savn.make_env(NAV)
    for seed in range(4):
        ep, nav, goal = episode_setup(env, seed)
        acts = optimal_actions(nav, ep["start"]["node"], ep["start"]["heading"], goal)
        assert len(acts) == ep["optimal_actions"]
        info, term = play(env, acts)
        assert term and info["success"] == 1.0
        assert info["spl"] == pytest.approx(1.0)
        assert info["sna"] == pytest.approx(1.0)


def test_a_path_twice_as_long_scores_spl_one_half():
    env = savn.make_env(NAV)
    done = 0
    for seed in range(40):
        ep, nav, goal = episode_setup(env, seed)
        path = env.scene().shortest_path(ep["start"]["node"], goal)
        k = len(path) - 1
        if k % 2:
            continue
        # To the target, back half way along the shortest path, to the target again.
        a1, n, h = along(nav, path[0], ep["start"]["heading"], path[1:])
        back = path[::-1][1 : k // 2 + 1]
        a2, n, h = along(nav, n, h, back)
        a3, n, h = along(nav, n, h, path[k // 2 + 1 :])
        assert n == goal
        info, term = play(env, a1 + a2 + a3 + [0])
        assert info["path_length"] == pytest.approx(2 * ep["geodesic_distance"])
        assert info["success"] == 1.0
        assert info["spl"] == pytest.approx(0.5)
        done += 1
        if done == 2:
            break
    assert done == 2, "no episodes with an even shortest path"


def test_turns_lower_sna_and_not_spl():
    env = savn.make_env(NAV)
    ep, nav, goal = episode_setup(env, 1)
    acts = optimal_actions(nav, ep["start"]["node"], ep["start"]["heading"], goal)
    info, _ = play(env, [2, 2, 2, 2] + acts)  # a full turn on the spot first
    assert info["success"] == 1.0
    assert info["spl"] == pytest.approx(1.0)
    assert info["sna"] == pytest.approx(len(acts) / (len(acts) + 4))
    assert info["sna"] < 1.0


def test_failure_scores_zero_on_every_metric():
    env = savn.make_env(NAV)
    ep, nav, goal = episode_setup(env, 2)
    path = env.scene().shortest_path(ep["start"]["node"], goal)
    acts, n, _ = along(nav, path[0], ep["start"]["heading"], path[1:-1])  # one step short
    assert n != goal
    info, term = play(env, acts + [0])
    assert term
    assert (info["success"], info["spl"], info["sna"]) == (0.0, 0.0, 0.0)
    assert info["path_length"] > 0


# ---------- baselines ----------


def _forward_table(nav: Navigator) -> np.ndarray:
    t = np.full((len(nav.positions), 4), -1, dtype=np.int64)
    for (n, h), m in nav.forward.items():
        t[n, h] = m
    return t


def monte_carlo_sr(nav, start, heading, goal, max_steps, walks, rng) -> float:
    """P(success) of random moves with perfect stopping, simulated on the graph: at each
    step, Stop if on the target (a success when the step count allows), else a uniform move
    of {MoveForward, TurnLeft, TurnRight}."""
    fwd = _forward_table(nav)
    node = np.full(walks, start)
    head = np.full(walks, heading)
    success = np.zeros(walks, dtype=bool)
    alive = np.ones(walks, dtype=bool)
    for _ in range(max_steps):
        on = alive & (node == goal)
        success |= on
        alive &= ~on
        a = rng.integers(1, 4, size=walks)
        nxt = fwd[node, head]
        move = alive & (a == 1) & (nxt >= 0)
        node = np.where(move, nxt, node)
        head = np.where(alive & (a == 2), (head + 1) % 4, head)
        head = np.where(alive & (a == 3), (head + 3) % 4, head)
    return float(success.mean())


def _eval_baseline(name, cfg, episodes, tmp_path, seed=0):
    from savn.models import BASELINES
    from savn.trajectories import evaluate_recorded

    return evaluate_recorded(
        BASELINES[name](seed),
        cfg,
        "test",
        episodes,
        0,
        8,
        tmp_path / "episodes",
        tmp_path / f"{name}.jsonl",
        progress=False,
    )


def _rows(path):
    return [json.loads(x) for x in path.read_text().splitlines()]


def test_random_perfect_stop_sr_within_its_monte_carlo_band(tmp_path):
    from savn.trajectories import load_dataset, scenes_by_id

    max_steps, n = 200, 300
    cfg = load_config({**NAV, "env": {**NAV["env"], "max_steps": max_steps}})
    s = _eval_baseline("random-perfect-stop", cfg, n, tmp_path)
    assert s["episodes"] == n
    eps = load_dataset(s["dataset"])["episodes"]
    scenes = scenes_by_id(cfg.env, "test")
    navs = {k: Navigator(v) for k, v in scenes.items()}
    rng = np.random.default_rng(0)
    walks = 400
    p = np.array(
        [
            monte_carlo_sr(
                navs[e["scene_id"]],
                e["start"]["node"],
                e["start"]["heading"],
                e["sources"][e["target"]]["node"],
                max_steps,
                walks,
                rng,
            )
            for e in eps
        ]
    )
    expected = p.mean()
    sd = np.sqrt((p * (1 - p)).sum() / n**2 * (1 + 1 / walks))
    assert 0.1 < expected < 0.9, expected  # a band that can fail on both sides
    assert sd < 0.04
    assert abs(s["success"] - expected) < 4 * sd, (s["success"], expected, sd)
    # The recorded actions replay on the graph to the env's own path length and collisions.
    for r in _rows(tmp_path / "random-perfect-stop.jsonl"):
        e = next(x for x in eps if x["episode_id"] == r["episode_id"])
        rep = navs[e["scene_id"]].replay(
            e["start"]["node"], e["start"]["heading"], [int(c) for c in r["actions"]]
        )
        assert len(r["actions"]) == r["num_actions"]
        assert rep["collisions"] == r["collisions"]
        assert rep["path_length"] == pytest.approx(r["path_length"], abs=1e-4)
        if r["success"]:
            assert rep["states"][-1][0] == e["sources"][e["target"]]["node"]


def test_forward_perfect_stop_scores_zero_when_its_first_move_collides(tmp_path):
    from savn.trajectories import load_dataset, scenes_by_id

    cfg = load_config({**NAV, "env": {**NAV["env"], "max_steps": 30}})
    s = _eval_baseline("forward-perfect-stop", cfg, 120, tmp_path)
    eps = {e["episode_id"]: e for e in load_dataset(s["dataset"])["episodes"]}
    navs = {k: Navigator(v) for k, v in scenes_by_id(cfg.env, "test").items()}
    blocked = 0
    for r in _rows(tmp_path / "forward-perfect-stop.jsonl"):
        e = eps[r["episode_id"]]
        if navs[e["scene_id"]].forward.get((e["start"]["node"], e["start"]["heading"])) is None:
            blocked += 1
            assert (r["success"], r["spl"], r["sna"]) == (0.0, 0.0, 0.0)
            assert r["collisions"] == r["num_actions"] == 30
            assert not r["stopped"]
    assert blocked > 0, "no episode starts facing a wall"


# ---------- the table ----------


def _summary(path, agent, sources, split, spl, sr, sna, privileged=False, episodes=100):
    d = {
        "agent": agent,
        "privileged": privileged,
        "episodes": episodes,
        "spl": spl,
        "success": sr,
        "sna": sna,
        "num_sources": sources,
        "sounds": {"bank": "synth", "split": split},
        "split": "test",
    }
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(d))


def test_table_reproduces_known_means_and_stds(tmp_path):
    from savn.cli import main

    vals = {"2-heard": [0.10, 0.20, 0.30], "3-unheard": [0.05, 0.05, 0.11]}
    for setting, xs in vals.items():
        n, split = setting.split("-")
        for k, x in enumerate(xs):
            _summary(
                tmp_path / "e" / f"dis-{setting}-{k}.json",
                "disentangler",
                int(n),
                split,
                x,
                min(1.0, 2 * x),
                x / 2,
            )
            _summary(
                tmp_path / "e" / f"rnd-{setting}-{k}.json",
                "random-perfect-stop",
                int(n),
                split,
                0.05,
                0.2,
                0.02,
                privileged=True,
            )
    (tmp_path / "e" / "extractor-summary.json").write_text(json.dumps({"best_val_mse": 1.0}))
    assert (
        main(
            [
                "table",
                str(tmp_path / "e"),
                "--paper",
                "--csv",
                str(tmp_path / "t.csv"),
                "--out",
                str(tmp_path / "t.md"),
            ]
        )
        == 0
    )
    import csv

    rows = {r["agent"]: r for r in csv.DictReader((tmp_path / "t.csv").open())}
    d = rows["disentangler"]
    assert float(d["2-heard/SPL"]) == pytest.approx(20.0)
    assert float(d["2-heard/SPL_std"]) == pytest.approx(10.0)
    assert float(d["2-heard/SR"]) == pytest.approx(40.0)
    assert float(d["2-heard/SNA_std"]) == pytest.approx(5.0)
    assert float(d["3-unheard/SPL"]) == pytest.approx(7.0)
    assert float(d["3-unheard/SPL_std"]) == pytest.approx(np.std([5, 5, 11], ddof=1))
    assert d["2-heard/SPL_paper"] == "12.8" and d["3-unheard/SR_paper"] == "8.4"
    assert d["2-heard/seeds"] == "3"
    assert rows["random-perfect-stop"]["privileged"] == "1"
    assert float(rows["random-perfect-stop"]["2-heard/SPL_std"]) == pytest.approx(0.0)
    md = (tmp_path / "t.md").read_text()
    # --paper: what differs from the report above the table (tests/test_newcomer.py), then it.
    assert md.startswith("What differs from the report")
    md = md[md.index("| agent") :]
    assert "random-perfect-stop †" in md
    assert "20.0 ± 10.0 (12.8)" in md
    head = md.splitlines()[0]
    assert "| 2-heard SPL | 2-heard SR | 2-heard SNA | 3-unheard SPL |" in head
    assert "2-unheard" not in head  # only the settings that were evaluated
    assert md.index("random-perfect-stop") < md.index("disentangler")


def test_table_names_a_bad_file_and_field(tmp_path, capsys):
    from savn.cli import main

    p = tmp_path / "bad.json"
    p.write_text(json.dumps({"agent": "x", "episodes": 3, "spl": 0.1, "success": 0.2}))
    assert main(["table", str(p)]) == 1
    err = capsys.readouterr().err
    assert "bad.json" in err and "`sna`" in err
    assert main(["table", str(tmp_path / "nothing")]) == 1


def test_breakdown_groups_by_distance_and_start_room(tmp_path):
    from savn import table

    rows = [
        {"geodesic_distance": 2.0, "same_room": True, "success": 1.0, "spl": 0.8, "sna": 0.5},
        {"geodesic_distance": 2.5, "same_room": False, "success": 0.0, "spl": 0.0, "sna": 0.0},
        {"geodesic_distance": 7.0, "same_room": False, "success": 1.0, "spl": 0.4, "sna": 0.2},
    ]
    p = tmp_path / "a.json"
    _summary(p, "extractor", 2, "heard", 0.4, 0.67, 0.23, episodes=3)
    p.with_suffix(".jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    got = {r["group"]: r for r in table.breakdown(table.collect([p]))}
    assert got["distance 0-3 m"]["episodes"] == 2
    assert got["distance 0-3 m"]["SPL"] == pytest.approx(40.0)
    assert got["distance 6-9 m"]["SR"] == pytest.approx(100.0)
    assert "distance 3-6 m" not in got
    assert got["target in start room"]["SNA"] == pytest.approx(50.0)
    assert got["target in another room"]["episodes"] == 2
    assert got["target in another room"]["SPL"] == pytest.approx(20.0)


def test_room_membership():
    from savn.scene import generate
    from savn.trajectories import room_index, same_room

    sj = {"rooms": [{"min": [0, 0], "max": [4, 3]}, {"min": [4, 0], "max": [8, 3]}]}
    assert room_index(sj, (1.0, 1.0)) == 0
    assert room_index(sj, (5.0, 2.9)) == 1
    assert room_index(sj, (8.2, 1.0)) == 1  # outside every room: the nearest
    # A single room holds every target; an apartment has targets in other rooms too.
    env = savn.make_env(NAV)
    for seed in range(5):
        env.reset(seed=seed)
        assert same_room(env.scene(), env.episode())
    scene = generate("apartment", 0)
    rooms = json.loads(scene.to_json())["rooms"]
    assert len(rooms) > 1
    pos = scene.graph()["positions"]
    idx = {room_index(json.loads(scene.to_json()), p) for p in pos}
    assert len(idx) == len(rooms)  # every room holds graph nodes


# ---------- reproduce end to end, then pictures from its outputs ----------


@pytest.fixture(scope="module")
def repro(tmp_path_factory):
    import yaml

    d = tmp_path_factory.mktemp("repro")
    cfg = d / "tiny.yaml"
    cfg.write_text(yaml.safe_dump(TINY))
    from savn.reproduce import Reproduction

    def make(out=d / "out"):
        return Reproduction(
            out,
            16,
            1,
            ["2-heard"],
            ["random-perfect-stop", "avnav-label", "extractor"],
            cfg,
            episodes=4,
            device="cpu",
            progress=False,
        )

    first = make()
    res = first.run()
    return {"dir": d / "out", "res": res, "make": make, "log": first.log}


def test_reproduce_runs_end_to_end_and_a_second_call_redoes_nothing(repro):
    out = repro["dir"]
    assert all(line.startswith("ran") for line in repro["log"]), repro["log"]
    assert len(repro["log"]) == 1 + 2 + 3  # pretrain, 2 trainings, 3 evaluations
    for a in ("random-perfect-stop", "avnav-label", "extractor"):
        s = json.loads((out / "eval" / "2-heard" / f"{a}-seed0.json").read_text())
        assert s["episodes"] == 4 and s["split"] == "test" and s["setting"] == "2-heard"
        rows = _rows(out / "eval" / "2-heard" / f"{a}-seed0.jsonl")
        assert len(rows) == 4 and all("actions" in r and "same_room" in r for r in rows)
    done = json.loads((out / "runs" / "2-heard" / "extractor" / "seed0" / "done.json").read_text())
    assert done["frames"] >= 16
    md = (out / "table.md").read_text()
    assert "avnav-label" in md and "extractor" in md and "random-perfect-stop †" in md
    assert (out / "table.csv").is_file() and (out / "breakdown.md").is_file()
    stamps = {p: p.stat().st_mtime_ns for p in out.rglob("*") if p.is_file()}
    again = repro["make"]()
    again.run()
    assert all(line.startswith("skipped") for line in again.log), again.log
    for p, t in stamps.items():
        if p.name not in ("table.md", "table.csv", "breakdown.md", "plan.json"):
            assert p.stat().st_mtime_ns == t, f"{p} was rewritten"


def test_reproduce_resumes_only_what_is_missing(repro, tmp_path):
    # On a copy: the module's reproduction stays as it was for the tests that read it.
    import shutil

    out = tmp_path / "out"
    shutil.copytree(repro["dir"], out)
    rd = out / "runs" / "2-heard" / "avnav-label" / "seed0"
    metrics = (rd / "metrics.jsonl").read_text()
    (rd / "done.json").unlink()  # as if interrupted after its last checkpoint
    ev = out / "eval" / "2-heard" / "avnav-label-seed0.json"
    before = json.loads(ev.read_text())
    ev.unlink()
    r = repro["make"](out)
    r.run()
    ran = [line for line in r.log if line.startswith("ran")]
    assert ran == ["ran train 2-heard avnav-label seed 0", "ran eval 2-heard avnav-label seed 0"]
    assert (rd / "metrics.jsonl").read_text() == metrics  # resumed at its budget: no update
    after = json.loads(ev.read_text())
    for k in ("success", "spl", "sna", "num_actions"):
        assert after[k] == before[k]


def test_reproduce_refuses_another_configuration_in_the_same_folder(repro):
    from savn import ConfigError
    from savn.reproduce import Reproduction

    r = repro["make"]()
    other = Reproduction(
        r.out,
        16,
        1,
        ["2-heard"],
        ["random-perfect-stop"],
        r.config,
        ["env.max_steps=7"],
        episodes=4,
        device="cpu",
        progress=False,
    )
    with pytest.raises(ConfigError, match="resolved_config_sha256"):
        other.run()


def _png_size(path):
    import matplotlib.image as mpimg

    im = mpimg.imread(path)
    return im.shape[1], im.shape[0]


def test_viz_trajectory_writes_the_expected_png(repro, tmp_path):
    from savn.cli import main
    from savn.viz import trajectory

    ev = repro["dir"] / "eval" / "2-heard"
    out = tmp_path / "traj.png"
    runs = [str(ev / "random-perfect-stop-seed0.json"), str(ev / "avnav-label-seed0.json")]
    eid = _rows(ev / "avnav-label-seed0.jsonl")[0]["episode_id"]
    assert main(["viz", "trajectory", "--episode", str(eid), "--runs", *runs, "-o", str(out)]) == 0
    w, h = trajectory.FIGSIZE
    assert _png_size(out) == (int(w * trajectory.DPI), int(h * trajectory.DPI))
    assert out.stat().st_size > 10_000


def test_viz_failures_counts_every_failure_and_writes_a_png(repro, tmp_path):
    from savn.cli import main
    from savn.viz import failures

    run = repro["dir"] / "eval" / "2-heard" / "avnav-label-seed0.json"
    out, js = tmp_path / "fail.png", tmp_path / "fail.json"
    assert main(["viz", "failures", str(run), "-o", str(out), "--json", str(js)]) == 0
    res = json.loads(js.read_text())
    rows = _rows(run.with_suffix(".jsonl"))
    assert res["failures"] == sum(1 for r in rows if not r["success"])
    assert sum(res["counts"].values()) == res["failures"]
    assert _png_size(out) == tuple(int(x * 100) for x in failures.FIGSIZE)
    # The random baseline times out; each drawn example is a failure of its category.
    run = run.with_name("random-perfect-stop-seed0.json")
    assert main(["viz", "failures", str(run), "-o", str(out), "--json", str(js)]) == 0
    res = json.loads(js.read_text())
    by_id = {r["episode_id"]: r for r in _rows(run.with_suffix(".jsonl"))}
    assert res["failures"] == sum(1 for r in by_id.values() if not r["success"])
    for cat, f in res["examples"].items():
        assert not by_id[f["episode_id"]]["success"]
        assert failures.categorise(f) == cat


def test_failure_categories():
    from savn.viz.failures import categorise

    base = {
        "success": False,
        "stopped": True,
        "to_target_m": 0.5,
        "to_distractor_m": 3.0,
        "revisit_share": 0.0,
        "in_place_share": 0.0,
        "grid": 0.5,
    }
    assert categorise({**base, "success": True}) is None
    assert categorise(base) == "stopped one step off"
    assert categorise({**base, "to_target_m": 3.0, "to_distractor_m": 0.5}) == (
        "walked to a distractor"
    )
    osc = {**base, "stopped": False, "to_target_m": 3.0, "in_place_share": 0.7}
    assert categorise(osc) == "timed out oscillating"
    assert categorise({**osc, "in_place_share": 0.1}) == "other"


def test_viz_tsne_scores_and_png(tmp_path):
    from savn.cli import main
    from savn.train import Trainer

    d = json.loads(json.dumps(TINY))
    d["model"]["agent"] = "disentangler-audio"
    d["train"]["frames"] = 16
    t = Trainer(load_config(d), tmp_path / "run", progress=False)
    t.save()
    out, js = tmp_path / "tsne.png", tmp_path / "tsne.json"
    argv = [
        "viz",
        "tsne",
        "--checkpoint",
        str(tmp_path / "run"),
        "--episodes",
        "12",
        "--max-points",
        "300",
        "-o",
        str(out),
        "--json",
        str(js),
        "--device",
        "cpu",
    ]
    assert main(argv) == 0
    res = json.loads(js.read_text())
    assert set(res["features"]) == {"gru", "audio"}
    for sc in res["features"].values():
        assert sc["points"] > 20 and sc["class_sets"] >= 2
        # Computed (not the NaN of too few points or groups); what the scores mean is
        # checked on constructed clusters in test_cluster_scores_on_known_clusters.
        assert np.isfinite(sc["silhouette"]) and np.isfinite(sc["knn_accuracy"])
        assert 1.0 / sc["class_sets"] <= sc["chance"] < 1.0
    w, h = _png_size(out)
    assert (w, h) == (int((7.5 * 2 + 3.5) * 100), 650)


def test_cluster_scores_on_known_clusters():
    """Four class sets, each a tight cone of directions (cosine distance) around its own axis:
    silhouette near 1 and the k-NN (grouped by episode) classifies every point; the same
    points with the labels shuffled: silhouette near 0, k-NN near chance (1/4)."""
    from savn.viz.tsne import cluster_scores

    rng = np.random.default_rng(0)
    per, dim = 60, 16
    axes = np.eye(dim)[:4] * 10.0
    x = np.concatenate([axes[c] + rng.normal(size=(per, dim)) * 0.3 for c in range(4)])
    labels = [f"set{c}" for c in range(4) for _ in range(per)]
    groups = np.tile(np.arange(per) // 6, 4)  # 10 "episodes", each holding every class set
    sc = cluster_scores(x, labels, groups)
    assert sc["points"] == 240 and sc["class_sets"] == 4 and sc["chance"] == 0.25
    assert sc["silhouette"] > 0.9 and sc["knn_accuracy"] == 1.0
    shuffled = list(rng.permutation(labels))
    sc = cluster_scores(x, shuffled, groups)
    assert abs(sc["silhouette"]) < 0.1 and sc["knn_accuracy"] < 0.45


def test_viz_episode_writes_gif_png_and_wav(repro, tmp_path):
    import soundfile as sf
    from savn.viz import episode

    rd = repro["dir"] / "runs" / "2-heard" / "extractor" / "seed0"
    res = episode.render_episode(
        rd,
        tmp_path / "ep",
        episode=1,
        episodes=4,
        max_steps=6,
        device="cpu",
        overrides=["env.vision.width=32", "env.vision.height=32"],
    )
    h, w = (
        int(episode.FRAME_SIZE[1] * episode.FRAME_DPI),
        int(episode.FRAME_SIZE[0] * episode.FRAME_DPI),
    )
    assert res["frame_shape"] == [h, w, 3]
    wav, sr = sf.read(tmp_path / "ep.wav")
    assert sr == 16000 and wav.shape == (16000 * res["steps"], 2)
    assert np.abs(wav).max() > 0.5  # normalised, not silent
    rows = -(-min(episode.SHEET_FRAMES, res["frames"]) // 2)
    assert _png_size(tmp_path / "ep.png") == (2 * w, rows * h)
    try:
        import imageio.v3 as iio
    except ImportError:
        pytest.skip("imageio not installed: GIF not checked")
    gif = iio.imread(tmp_path / "ep.gif")
    assert gif.shape[0] == res["frames"] and gif.shape[1:3] == (h, w)


def test_reproduce_command_line_with_a_baseline_only(tmp_path, capsys):
    import yaml
    from savn.cli import main

    cfg = tmp_path / "tiny.yaml"
    cfg.write_text(yaml.safe_dump(TINY))
    argv = ["reproduce", "--config", str(cfg), "--frames", "16", "--seeds", "2", "--settings",
            "2-heard", "--agents", "forward-perfect-stop", "--episodes", "3", "--out",
            str(tmp_path / "o"), "--no-progress"]  # fmt: skip
    assert main(argv) == 0
    printed = capsys.readouterr().out
    assert "[2/2] eval 2-heard forward-perfect-stop seed 1" in printed
    assert "forward-perfect-stop †" in (tmp_path / "o" / "table.md").read_text()
    assert main(argv) == 0
    assert capsys.readouterr().out.count("already done") == 2
