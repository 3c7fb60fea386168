"""The gymnasium API over the Rust batch: spaces, autoreset, metrics, errors, determinism."""

import hashlib
import json

import gymnasium as gym
import networkx as nx
import numpy as np
import pytest
import savn
from gymnasium.utils.env_checker import check_env
from gymnasium.vector import AutoresetMode
from savn.envs import SavnVectorEnv


@pytest.fixture(scope="module")
def venv():
    env = savn.make_vector_env({"env": {"sensors": ["pose"]}}, num_envs=6)
    yield env
    env.close()


def test_env_checker_passes():
    env = savn.make_env()
    check_env(env, skip_render_check=True)


def test_spaces_and_metadata(venv):
    assert venv.metadata["autoreset_mode"] == AutoresetMode.NEXT_STEP
    obs, info = venv.reset(seed=3)
    assert venv.observation_space.contains(obs)
    assert obs["pose"].shape == (6, 4)
    assert info["classes_present"].shape == (6, 10)
    # Each episode has 2 sources of distinct classes, the target among them.
    assert np.all(info["classes_present"].sum(1) == 2)
    rows = np.arange(6)
    assert np.all(info["classes_present"][rows, info["target_class"]] == 1)
    assert np.array_equal(obs["target_class"], info["target_class"])


def _nx_graph(g):
    G = nx.Graph()
    G.add_nodes_from(range(len(g["positions"])))
    for a, b in g["edges"]:
        G.add_edge(
            int(a), int(b), weight=float(np.linalg.norm(g["positions"][a] - g["positions"][b]))
        )
    return G


def test_geodesics_match_networkx():
    env = savn.make_env()
    for seed in range(4):
        obs, info = env.reset(seed=seed)
        g = env.graph()
        G = _nx_graph(g)
        ep = env.episode()
        goal = ep["sources"][ep["target"]]["node"]
        ref = nx.single_source_dijkstra_path_length(G, goal)
        ours = env.scene().geodesic_from(goal)
        assert len(ref) == len(ours)  # one connected component
        for node, d in ref.items():
            assert ours[node] == pytest.approx(d, abs=1e-9)
        assert info["geodesic"] == pytest.approx(ref[ep["start"]["node"]], abs=1e-6)
        assert ep["geodesic_distance"] == pytest.approx(ref[ep["start"]["node"]], abs=1e-9)


def _follow_path(env, scene, ep):
    """Actions along the shortest path (turning as needed) then Stop."""
    pos = scene.graph()["positions"]
    path = scene.shortest_path(ep["start"]["node"], ep["sources"][ep["target"]]["node"])
    heading = ep["start"]["heading"]
    dirs = {(0, 1): 0, (-1, 0): 1, (0, -1): 2, (1, 0): 3}
    acts = []
    for a, b in zip(path, path[1:], strict=False):
        d = tuple(np.sign(np.round(pos[b] - pos[a], 6)).astype(int))
        want = dirs[d]
        while heading != want:
            left = (want - heading) % 4
            if left == 1:
                acts.append(2)
                heading = (heading + 1) % 4
            else:
                acts.append(3)
                heading = (heading + 3) % 4
        acts.append(1)
    return acts + [0]


def test_shortest_path_agent_succeeds_with_spl_one():
    env = savn.make_env()
    for seed in range(5):
        env.reset(seed=seed)
        ep = env.episode()
        acts = _follow_path(env, env.scene(), ep)
        total = 0.0
        for i, a in enumerate(acts):
            obs, r, term, trunc, info = env.step(a)
            total += r
            if i < len(acts) - 1:
                assert not term
        assert term and not trunc
        assert info["success"] == 1.0
        assert info["spl"] == pytest.approx(1.0)
        assert info["path_length"] == pytest.approx(ep["geodesic_distance"])
        assert info["num_actions"] == len(acts)
        assert info["sna"] == pytest.approx(min(1.0, ep["optimal_actions"] / len(acts)))
        forwards = acts.count(1)
        assert total == pytest.approx(10 + 0.25 * forwards - 0.01 * len(acts), abs=1e-4)


def test_next_step_autoreset(venv):
    venv.reset(seed=1)
    ep0 = venv.episode(0)
    acts = np.full(6, 2)
    acts[0] = 0  # env 0 stops
    _, r, term, trunc, info = venv.step(acts)
    assert term[0] and not term[1:].any()
    assert info["num_actions"][0] == 1
    _, r, term, trunc, info = venv.step(np.ones(6, dtype=np.int64))
    assert info["is_first"][0] and not info["is_first"][1:].any()
    assert r[0] == 0.0 and not term[0]
    assert venv.episode(0) != ep0


def test_autoreset_step_returns_the_next_episodes_first_observation_and_ignores_its_action():
    cfg = {"env": {"sensors": ["pose"]}}
    a, b = (savn.make_vector_env(cfg, num_envs=3) for _ in range(2))
    for env in (a, b):
        env.reset(seed=4)
        env.step(np.array([0, 2, 2]))  # env 0 stops: its episode ends
    # The autoreset step: env 0 gets different actions in the two batches.
    obs_a, r_a, term_a, _, info_a = a.step(np.array([1, 2, 2]))
    obs_b, r_b, term_b, _, info_b = b.step(np.array([3, 2, 2]))
    np.testing.assert_array_equal(obs_a["pose"][0], obs_b["pose"][0])
    assert r_a[0] == r_b[0] == 0.0 and not term_a[0] and not term_b[0]
    # It is the new episode's first observation: at its start pose, step 0.
    ep = a.episode(0)
    pos = a.scenes()[a._sim.scene_index(0)].graph()["positions"][ep["start"]["node"]]
    x, y, heading, step = obs_a["pose"][0]
    assert (x, y) == pytest.approx(tuple(pos))
    assert heading == pytest.approx(ep["start"]["heading"] * np.pi / 2)
    assert step == 0 and info_a["step"][0] == 0 and info_a["is_first"][0]
    assert info_a["geodesic"][0] == pytest.approx(ep["geodesic_distance"])


def test_episode_metrics_are_zero_on_steps_where_no_episode_ends():
    env = savn.make_vector_env({"env": {"max_steps": 6, "sensors": ["pose"]}}, num_envs=4)
    env.reset(seed=2)
    rng = np.random.default_rng(3)
    ended = 0
    for _ in range(40):
        _, _, term, trunc, info = env.step(rng.integers(0, 4, 4))
        running = ~(term | trunc)
        ended += int((~running).sum())
        for k in ("success", "spl", "sna", "path_length", "num_actions", "collisions"):
            assert not info[k][running].any(), k
        # Where an episode ends its metrics are there: it took at least one action.
        assert (info["num_actions"][~running] >= 1).all()
    assert ended > 0


def test_truncation_at_max_steps():
    env = savn.make_vector_env({"env": {"max_steps": 7, "sensors": ["pose"]}}, num_envs=2)
    env.reset(seed=0)
    for i in range(7):
        _, _, term, trunc, _ = env.step(np.array([2, 3]))
        assert not term.any()
        assert trunc.all() == (i == 6)


@pytest.mark.parametrize(
    "actions,match",
    [
        (np.zeros(5, dtype=np.int64), r"shape \(6,\)"),
        (np.full(6, 0.5), "dtype float64"),
        (np.array([0, 1, 2, 3, 4, 0]), "got 4 at env 4"),
        (np.array([0, -1, 2, 3, 1, 0]), "got -1 at env 1"),
    ],
)
def test_bad_actions_raise(venv, actions, match):
    venv.reset(seed=0)
    with pytest.raises(savn.ActionError, match=match):
        venv.step(actions)


def test_config_errors_name_the_key():
    with pytest.raises(savn.ConfigError, match="env.episode.num_source"):
        savn.make_env({"env": {"episode": {"num_source": 3}}})
    with pytest.raises(savn.ConfigError, match="soundz"):
        savn.make_env({"soundz": {}})
    with pytest.raises(savn.ConfigError, match="max_steps"):
        savn.make_env({"env": {"max_steps": 0}})
    with pytest.raises(savn.ConfigError, match="sensors"):
        savn.make_env({"env": {"sensors": ["sonar"]}})
    with pytest.raises(savn.ConfigError, match="num_sources"):
        savn.make_env({"env": {"episode": {"num_sources": 11}}})
    with pytest.raises(ValueError, match="--set"):
        savn.make_env(None, overrides=["env.max_steps"])


def test_dataset_round_trip_and_errors(tmp_path):
    from savn import episodes

    cfg = savn.config.load_config(None)
    counts = episodes.generate(cfg, "val", 50, 4, tmp_path / "a.json.gz")
    episodes.generate(cfg, "val", 50, 4, tmp_path / "b.json.gz")
    assert sum(counts.values()) == 50
    a, b = (tmp_path / "a.json.gz").read_bytes(), (tmp_path / "b.json.gz").read_bytes()
    assert a == b
    env = SavnVectorEnv(
        {"env": {"split": "val", "episode_order": "sequential"}},
        2,
        episodes=str(tmp_path / "a.json.gz"),
    )
    env.reset(seed=0)
    ds = episodes.load(tmp_path / "a.json.gz")
    assert env.episode(0) == ds["episodes"][0]
    assert env.episode(1) == ds["episodes"][1]
    (tmp_path / "t.json.gz").write_bytes(a[: len(a) // 2])
    with pytest.raises(savn.DatasetError, match="t.json.gz"):
        savn.make_env({"env": {"split": "val"}}, episodes=str(tmp_path / "t.json.gz"))
    with pytest.raises(FileNotFoundError, match="missing.json.gz"):
        savn.make_env({"env": {"split": "val"}}, episodes=str(tmp_path / "missing.json.gz"))
    with pytest.raises(savn.DatasetError, match="split `val`"):
        savn.make_env({"env": {"split": "test"}}, episodes=str(tmp_path / "a.json.gz"))


def _rollout_digest(num_threads: int) -> str:
    """SHA-256 of every observation, reward, flag and metric of a short seeded rollout."""
    cfg = {
        "env": {
            "num_threads": num_threads,
            "sensors": ["pose", "depth", "audio"],
            "scenes": {"train": 2},
            "audio": {"rays": 200},
            "vision": {"width": 16, "height": 16},
        }
    }
    env = savn.make_vector_env(cfg, num_envs=4)
    env.reset(seed=5)
    h = hashlib.sha256()
    rng = np.random.default_rng(0)
    for _ in range(30):
        obs, r, te, tr, info = env.step(rng.integers(0, 4, 4))
        for k in sorted(obs):
            h.update(np.ascontiguousarray(obs[k]).tobytes())
        for a in (r, te, tr, info["spl"], info["geodesic"]):
            h.update(np.ascontiguousarray(a).tobytes())
    return h.hexdigest()


def test_identical_outputs_for_1_and_2_threads():
    assert _rollout_digest(1) == _rollout_digest(2)


def test_scene_errors_name_the_field(tmp_path):
    good = json.loads(savn.scene.shoebox(4, 3, 2.5).to_json())
    bad = dict(good)
    del bad["walls"]
    with pytest.raises(savn.SceneError, match="walls"):
        savn.scene.from_json(json.dumps(bad))
    bad = json.loads(json.dumps(good))
    bad["walls"][2]["b"] = bad["walls"][2]["a"]
    with pytest.raises(savn.SceneError, match=r"walls\[2\]"):
        savn.scene.from_json(json.dumps(bad))
    bad = json.loads(json.dumps(good))
    bad["boxes"].append(
        {"label": "x", "min": [-3, 0], "max": [-2, 1], "height": 1, "material": "wood"}
    )
    with pytest.raises(savn.SceneError, match="boxes"):
        savn.scene.from_json(json.dumps(bad))
    bad = json.loads(json.dumps(good))
    bad["walls"][0]["material"] = "cheese"
    with pytest.raises(savn.SceneError, match="cheese"):
        savn.scene.from_json(json.dumps(bad))
    with pytest.raises(FileNotFoundError):
        savn.scene.load(tmp_path / "nope.json")
    s = savn.scene.generate("office", 3)
    s.save(tmp_path / "o.json")
    assert savn.scene.load(tmp_path / "o.json").to_json() == s.to_json()
    with pytest.raises(savn.SavnError, match="kind"):
        savn.scene.generate("castle", 0)


def test_gym_step_before_reset_raises():
    env = savn.make_vector_env(None, 2)
    with pytest.raises(gym.error.ResetNeeded):
        env.step(np.zeros(2, dtype=np.int64))


def test_visual_sensors_in_the_vector_env():
    env = savn.make_vector_env({"env": {"sensors": ["pose", "rgb", "depth"]}}, num_envs=3)
    obs, _ = env.reset(seed=2)
    assert env.observation_space.contains(obs)
    assert obs["rgb"].shape == (3, 64, 64, 3) and obs["rgb"].dtype == np.uint8
    assert obs["depth"].shape == (3, 64, 64, 1) and obs["depth"].dtype == np.float32
    assert 0.0 <= obs["depth"].min() and obs["depth"].max() <= 1.0
    # A turn changes the view; the same pose after four turns gives the same frame back.
    first = obs["rgb"].copy()
    for _ in range(4):
        obs, *_ = env.step(np.full(3, 2))
    assert np.array_equal(obs["rgb"], first)
    obs, *_ = env.step(np.full(3, 2))
    assert not np.array_equal(obs["rgb"], first)


@pytest.mark.parametrize("split", ["val", "test"])
def test_unheard_episodes_draw_only_their_splits_clips(split):
    """Env level (#35): with sounds.split = unheard, every source of every episode of the
    `split` scenes plays a clip of that split of the bank (8:1:1 per class, so a filter that
    let every clip through would show train clips in ~80 % of the draws), of its class; with
    heard, the same scenes draw train clips too."""

    def clips(sound_split):
        env = savn.make_vector_env(
            {"env": {"sensors": ["pose"], "split": split}, "sounds": {"split": sound_split}},
            num_envs=4,
        )
        out = []
        for seed in range(6):
            env.reset(seed=seed)
            for i in range(env.num_envs):
                out += [(s["clip_id"], s["class_id"]) for s in env.episode(i)["sources"]]
        bank = env.bank
        env.close()
        return bank, out

    bank, unheard = clips("unheard")
    assert len(unheard) == 48
    for clip, cls in unheard:
        assert bank.meta[clip]["split"] == split, (clip, bank.meta[clip])
        assert bank.class_ids[clip] == cls
    _, heard = clips("heard")
    assert sum(bank.meta[c]["split"] == "train" for c, _ in heard) >= len(heard) // 2


def test_min_spacing_and_min_geodesic_reach_the_sampler():
    """Non-default episode.min_spacing / min_geodesic hold for every sampled episode (start and
    sources pairwise >= min_spacing apart on the graph's positions, geodesic >= min_geodesic),
    while the defaults (1.5 m) give episodes that break both: the values reach the sampler."""

    def episodes(episode_cfg):
        env = savn.make_env({"env": {"sensors": ["pose"], "episode": episode_cfg}})
        rows = []
        for seed in range(24):
            env.reset(seed=seed)
            ep, pos = env.episode(), env.graph()["positions"]
            pts = [pos[ep["start"]["node"]]] + [pos[s["node"]] for s in ep["sources"]]
            pairs = [(a, b) for j, a in enumerate(pts) for b in pts[j + 1 :]]
            gaps = [np.linalg.norm(np.subtract(a, b)) for a, b in pairs]
            rows.append((min(gaps), ep["geodesic_distance"]))
        env.close()
        return np.array(rows)

    strict = episodes({"min_spacing": 3.0, "min_geodesic": 5.0})
    assert strict[:, 0].min() >= 3.0 - 1e-9 and strict[:, 1].min() >= 5.0 - 1e-9
    loose = episodes({})
    assert (loose[:, 0] < 3.0).any() and (loose[:, 1] < 5.0).any()
    assert loose[:, 0].min() >= 1.5 - 1e-9 and loose[:, 1].min() >= 1.5 - 1e-9
