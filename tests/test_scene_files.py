"""Scene files as a scene set (`env.scenes: {name: files, train: [...], val: [...], test:
[...]}`): a config on JSON scene files trains and evaluates, a procedural scene saved to a file
plays exactly as the procedural one, paths and globs resolve as documented
(docs/scene-format.md), the bake is keyed by the scene's content, and bad input is named."""

from __future__ import annotations

import json

import numpy as np
import pytest
import yaml
from conftest import tiny_train
from savn import ConfigError, _sim, bake, scene
from savn.cli import main
from savn.config import load_config
from savn.envs import make_vector_env

FRAMES_PER_UPDATE = 8 * 2  # tiny_train: rollout steps x envs


def _rooms(folder, names, seed0=0):
    """One procedural single room per name, saved as `folder/name.json` (id = name)."""
    folder.mkdir(parents=True, exist_ok=True)
    paths = []
    for k, name in enumerate(names):
        p = folder / f"{name}.json"
        scene.generate("room", seed=seed0 + k, id=name).save(p)
        paths.append(p)
    return paths


def _files_env(train, val, test, **extra) -> dict:
    env = json.loads(json.dumps(tiny_train()["env"]))
    env["scenes"] = {"name": "files", "train": train, "val": val, "test": test, **extra}
    return env


def test_a_config_on_three_scene_files_trains_two_updates_and_evaluates(tmp_path, capsys):
    _rooms(tmp_path / "scenes", ["flat-a", "flat-b", "flat-c"])
    # Paths in a config file are relative to its folder, not to the working directory.
    cfg_dir = tmp_path / "configs"
    cfg_dir.mkdir()
    d = tiny_train(train={"frames": 2 * FRAMES_PER_UPDATE})
    d["env"] = _files_env(
        ["../scenes/flat-[a]*.json"], ["../scenes/flat-b.json"], ["../scenes/flat-c.json"]
    )
    cfg_file = cfg_dir / "files.yaml"
    cfg_file.write_text(yaml.safe_dump(d))
    run = tmp_path / "run"
    assert main(["train", "--no-progress", "--config", str(cfg_file), "--run-dir", str(run)]) == 0
    lines = (run / "metrics.jsonl").read_text().splitlines()
    assert [json.loads(x)["update"] for x in lines] == [1, 2]
    # The run records the files it trained on (absolute, the glob expanded).
    saved = yaml.safe_load((run / "config.yaml").read_text())["env"]["scenes"]
    assert saved["train"] == [str(tmp_path / "scenes" / "flat-a.json")]
    assert saved["test"] == [str(tmp_path / "scenes" / "flat-c.json")]
    capsys.readouterr()
    out = tmp_path / "eval.json"
    argv = ["eval", "--no-progress", "--checkpoint", str(run), "--split", "test"]
    assert main([*argv, "--episodes", "3", "--envs", "2", "--json", str(out)]) == 0
    s = json.loads(out.read_text())
    assert s["episodes"] == 3 and 0.0 <= s["spl"] <= s["success"] <= 1.0
    rows = [json.loads(x) for x in out.with_suffix(".jsonl").read_text().splitlines()]
    assert len(rows) == 3 and {r["scene_id"] for r in rows} == {"flat-c"}


def _walk(env_cfg, steps=25, num_envs=3):
    env = make_vector_env({"env": env_cfg}, num_envs=num_envs)
    obs, info = env.reset(seed=11)
    rng = np.random.default_rng(5)
    trace = [({k: v.copy() for k, v in obs.items()}, None, None)]
    for _ in range(steps):
        obs, rew, term, trunc, info = env.step(rng.integers(0, 4, size=num_envs))
        trace.append(({k: v.copy() for k, v in obs.items()}, rew.copy(), term.copy()))
    env.close()
    return trace


def test_a_procedural_scene_saved_to_a_file_plays_exactly_as_the_procedural_one(tmp_path):
    """Episodes are drawn from (seed, scene id, index) on the scene's graph, so the same scene
    (id and geometry) gives the same episodes and observations from either source."""
    proc = json.loads(json.dumps(tiny_train()["env"]))
    proc["sensors"] = ["audio", "depth", "pose"]
    pcfg = load_config({"env": proc})
    lists = {}
    for split in ("train", "val", "test"):
        lists[split] = []
        for s in _sim.scene_set(pcfg.env_json(), split):
            p = tmp_path / f"{s.id}.json"
            s.save(p)
            lists[split].append(str(p))
    files = {**proc, "scenes": {"name": "files", **lists}}
    fcfg = load_config({"env": files})
    for split in ("train", "val", "test"):
        a = _sim.scene_set(pcfg.env_json(), split)
        b = _sim.scene_set(fcfg.env_json(), split)
        assert [s.id for s in a] == [s.id for s in b]
        assert [s.to_json() for s in a] == [s.to_json() for s in b]
        for sa, sb in zip(a, b, strict=True):
            ga, gb = sa.graph(), sb.graph()
            np.testing.assert_array_equal(ga["positions"], gb["positions"])
            np.testing.assert_array_equal(ga["edges"], gb["edges"])
    from savn import episodes

    ea = episodes.sample(pcfg, "val", 6, seed=3)
    eb = episodes.sample(fcfg, "val", 6, seed=3)
    assert ea == eb and len(ea) == 6
    ta, tb = _walk(proc), _walk(files)
    for (oa, ra, da), (ob, rb, db) in zip(ta, tb, strict=True):
        assert oa.keys() == ob.keys()
        for k in oa:
            np.testing.assert_array_equal(oa[k], ob[k], err_msg=k)
        if ra is not None:
            np.testing.assert_array_equal(ra, rb)
            np.testing.assert_array_equal(da, db)
    # The audio is not trivially equal (silence would pass the comparison above).
    assert max(float(np.abs(o["audio"]).max()) for o, _, _ in ta) > 0.0


def test_paths_resolve_against_the_config_file_globs_sorted_and_set_against_the_cwd(
    tmp_path, monkeypatch
):
    _rooms(tmp_path / "data", ["z-room", "a-room", "m-room"])
    _rooms(tmp_path / "other", ["v-room", "t-room"], seed0=10)
    cfg_file = tmp_path / "data" / "c.yaml"
    cfg_file.write_text(
        yaml.safe_dump({"env": _files_env(["*-room.json"], ["../other/v-room.json"], ["x.json"])})
    )
    monkeypatch.chdir(tmp_path / "other")
    # `test: [x.json]` in the file does not exist; the override replaces it, from the cwd.
    with pytest.raises(ConfigError, match=r"env\.scenes\.test\[0\]`: .*x\.json: no such file"):
        load_config(cfg_file)
    cfg = load_config(cfg_file, ["env.scenes.test=[t-room.json]"])
    assert cfg.env["scenes"]["train"] == [
        str(tmp_path / "data" / f"{n}-room.json") for n in ("a", "m", "z")
    ]
    assert cfg.env["scenes"]["test"] == [str(tmp_path / "other" / "t-room.json")]
    assert [s.id for s in _sim.scene_set(cfg.env_json(), "train")] == ["a-room", "m-room", "z-room"]
    # A resolved config resolves to itself (a run's saved config.yaml, a resume).
    assert load_config(cfg.to_dict()).env == cfg.env


def _err(env, match, exc=ConfigError):
    with pytest.raises(exc, match=match) as e:
        load_config({"env": env})
    return str(e.value)


def test_bad_scene_file_lists_are_named(tmp_path):
    a, b, c, _ = (str(p) for p in _rooms(tmp_path, ["a", "b", "c", "d"]))
    bad = tmp_path / "bad.json"
    j = json.loads(scene.load(a).to_json())
    j["id"] = "bad"
    j["walls"][0]["material"] = "cheese"
    bad.write_text(json.dumps(j))
    # An invalid file: the entry and the path, and the field inside the file.
    msg = _err(
        _files_env([a, b, str(bad)], [c], [str(tmp_path / "d*.json")]), r"scenes\.train\[2\]"
    )
    assert str(bad) in msg and "walls[0].material" in msg and "cheese" in msg, msg
    # Not JSON, a folder, a missing file, a pattern matching nothing.
    (tmp_path / "junk.json").write_text("{not json")
    msg = _err(_files_env([a], [b], [str(tmp_path / "junk.json")]), r"scenes\.test\[0\]")
    assert str(tmp_path / "junk.json") in msg
    (tmp_path / "dir.json").mkdir()
    _err(
        _files_env([a], [b, str(tmp_path / "dir.json")], [c]),
        r"env\.scenes\.val\[1\]`: .*not a file",
    )
    _err(
        _files_env([a, str(tmp_path / "gone.json")], [b], [c]),
        r"env\.scenes\.train\[1\]`: .*gone\.json: no such file",
    )
    _err(
        _files_env([str(tmp_path / "q*.json")], [b], [c]),
        r"env\.scenes\.train\[0\]`: the pattern .*matches no file",
    )
    # An empty split, a split left at its procedural count, lists without `files`.
    _err(_files_env([a], [], [c]), r"scenes\.val`: expected at least one scene file")
    env = _files_env([a], [b], [c])
    del env["scenes"]["test"]
    _err(env, r"scenes\.test`: expected a list of scene files .* got the count 5")
    _err(
        {"scenes": {"train": [a]}},
        r"scenes\.train`: a list of scene files needs scenes\.name: files",
    )
    _err(
        {"scenes": {"name": "mine"}}, r"scenes\.name`: expected `procedural` or `files`, got `mine`"
    )
    _err(_files_env([a], [b], [c], kinds=["room"]), r"scenes\.kinds`: only procedural")
    _err(_files_env([a], [b], [c], seed=3), r"scenes\.seed`: only procedural")
    _err(_files_env([a, 3], [b], [c]), r"scenes\.train")
    _err(_files_env([a, ""], [b], [c]), r"scenes\.train\[1\]`: expected a scene file path")


def test_a_scene_in_two_splits_is_refused(tmp_path):
    """Duplicates are errors, not warnings: a scene in train and test would evaluate on a
    training scene, and two scenes with one id would be confused by datasets and bakes."""
    a, b, c = (str(p) for p in _rooms(tmp_path, ["a", "b", "c"]))
    msg = _err(
        _files_env([a, b], [c], [a]),
        r"scenes\.test\[0\]`: .*listed twice \(also as scenes\.train\[0\]\)",
    )
    assert a in msg
    # The same file through a glob and by name.
    _err(
        _files_env([a, str(tmp_path / "[a].json")], [b], [c]),
        r"scenes\.train\[1\]`: .*listed twice",
    )
    # The same geometry under another id, in another split.
    j = json.loads(scene.load(a).to_json())
    j["id"] = "a-copy"
    (tmp_path / "a-copy.json").write_text(json.dumps(j, indent=1))
    msg = _err(
        _files_env([a], [str(tmp_path / "a-copy.json")], [c]),
        r"scenes\.val\[0\]`: .*the same scene as scenes\.train\[0\]",
    )
    # Another scene under an id already taken.
    j = json.loads(scene.load(b).to_json())
    j["id"] = "a"
    (tmp_path / "b-as-a.json").write_text(json.dumps(j))
    msg = _err(
        _files_env([a], [b], [str(tmp_path / "b-as-a.json")]),
        r"scenes\.test\[0\]`: .*scene id `a` is also the id of scenes\.train\[0\]",
    )
    assert "b-as-a.json" in msg


TINY_BAKE = {
    "audio": {"rays": 40, "ism_order": 1},
    "sensors": ["audio"],
    "episode": {"num_sources": 2},
}


def test_the_bake_is_keyed_by_the_scene_content_not_its_file_or_set(tmp_path, capsys):
    proc = {"scenes": {"kinds": ["room"], "train": 1}, **TINY_BAKE}
    d = tmp_path / "bake"
    pcfg = load_config({"env": {**proc, "audio": {**TINY_BAKE["audio"], "bake_dir": str(d)}}})
    (s,) = _sim.scene_set(pcfg.env_json(), "train")
    path = tmp_path / "mine.json"
    s.save(path)
    others = _rooms(tmp_path / "o", ["v", "t"], seed0=50)
    files = {
        **TINY_BAKE,
        "audio": {**TINY_BAKE["audio"], "bake_dir": str(d)},
        "scenes": {
            "name": "files",
            "train": [str(path)],
            "val": [str(others[0])],
            "test": [str(others[1])],
        },
    }
    fcfg = load_config({"env": files})
    assert bake.missing(fcfg) == (1, 1)
    (tmp_path / "f.yaml").write_text(yaml.safe_dump({"env": files}))
    assert main(["acoustics", "bake", "--config", str(tmp_path / "f.yaml"), "--no-progress"]) == 0
    assert "1 scenes (1 baked now)" in capsys.readouterr().out
    assert bake.missing(fcfg) == (0, 1)
    # The procedural scene it was saved from is the same content: the same bake serves it.
    assert bake.missing(pcfg) == (0, 1)
    # The same scene in a differently formatted file (another path, another layout).
    moved = tmp_path / "moved.json"
    moved.write_text(json.dumps(json.loads(path.read_text()), indent=None, separators=(",", ":")))
    assert moved.read_bytes() != path.read_bytes()
    files2 = {**files, "scenes": {**files["scenes"], "train": [str(moved)]}}
    assert bake.missing(load_config({"env": files2})) == (0, 1)
    # An edited scene (one wall's material) is another scene: no bake found for it.
    j = json.loads(path.read_text())
    j["walls"][0]["material"] = "concrete" if j["walls"][0]["material"] != "concrete" else "brick"
    edited = tmp_path / "edited.json"
    edited.write_text(json.dumps(j))
    files3 = {**files, "scenes": {**files["scenes"], "train": [str(edited)]}}
    assert bake.missing(load_config({"env": files3})) == (1, 1)
