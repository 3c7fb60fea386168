"""Hostile and careless input (issue 14): datasets from elsewhere, bounded sizes, clear errors,
closed and shared envs. Each test fails without the fix it names."""

from __future__ import annotations

import gzip
import json
import os
import threading
import time

import gymnasium as gym
import numpy as np
import pytest
import savn
from conftest import cpu_seconds, default_sigint
from savn import _sim, cli, episodes
from savn.config import load_config
from savn.envs import SavnVectorEnv

POSE = {"sensors": ["pose"]}


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    """A small val dataset of the default config (2 sources, 0.5 m grid, synth/heard)."""
    path = tmp_path_factory.mktemp("ds") / "val.json.gz"
    episodes.generate(load_config(None), "val", 24, 3, path)
    return path


def _env(ds, env=None, sounds=None, n=2):
    cfg = {"env": {"split": "val", **POSE, **(env or {})}}
    if sounds:
        cfg["sounds"] = sounds
    return SavnVectorEnv(cfg, n, episodes=str(ds))


def _edited(ds, tmp_path, edit, name="edited.json.gz"):
    doc = json.loads(gzip.decompress(ds.read_bytes()))
    edit(doc)
    out = tmp_path / name
    out.write_bytes(gzip.compress(json.dumps(doc).encode()))
    return out


# --- silent mismatches ----------------------------------------------------------------------


def test_dataset_header_records_grid_and_fingerprint(dataset):
    ds = episodes.load(dataset)
    assert ds["grid_size"] == 0.5
    assert len(ds["scene_fingerprint"]) == 16
    _env(dataset).reset(seed=0)  # plays on the config it was made on


def test_dataset_from_another_grid_is_rejected(dataset):
    with pytest.raises(savn.DatasetError, match=r"0.5 m navigation grid.*nav.grid_size is 0.25"):
        _env(dataset, {"nav": {"grid_size": 0.25, "agent_radius": 0.1}})


def test_dataset_without_header_fields_is_still_checked_per_episode(dataset, tmp_path):
    def strip(doc):
        del doc["grid_size"], doc["scene_fingerprint"]

    old = _edited(dataset, tmp_path, strip)
    _env(old).reset(seed=0)  # files written before the fields existed still play
    # ... but not on another grid: the sources no longer sit on their nodes.
    with pytest.raises(savn.DatasetError, match=r"episodes\[\d+\].*(another grid|node)"):
        _env(old, {"nav": {"grid_size": 0.25, "agent_radius": 0.1}})


def test_dataset_fingerprint_mismatch_is_rejected(dataset, tmp_path):
    bad = _edited(dataset, tmp_path, lambda d: d.update(scene_fingerprint="0" * 16))
    with pytest.raises(savn.DatasetError, match="scene_fingerprint"):
        _env(bad)


@pytest.mark.parametrize(
    "field, value, match",
    [
        ("geodesic_distance", 99.0, r"episodes\[3\].*geodesic_distance is 99"),
        ("optimal_actions", 1, r"episodes\[3\].*optimal_actions is 1 but the graph gives"),
    ],
)
def test_edited_metrics_fields_are_rejected(dataset, tmp_path, field, value, match):
    bad = _edited(dataset, tmp_path, lambda d: d["episodes"][3].update({field: value}))
    with pytest.raises(savn.DatasetError, match=match):
        _env(bad)


def test_source_off_its_node_is_rejected(dataset, tmp_path):
    def move(doc):
        doc["episodes"][5]["sources"][1]["position"][0] += 3.7

    with pytest.raises(savn.DatasetError, match=r"episodes\[5\].*sources\[1\]"):
        _env(_edited(dataset, tmp_path, move))


def test_dataset_sound_split_and_bank_are_checked(dataset):
    with pytest.raises(savn.DatasetError, match=r"split `heard`.*split `unheard`"):
        _env(dataset, sounds={"split": "unheard"})


def test_dataset_num_sources_is_checked(dataset):
    with pytest.raises(savn.DatasetError, match=r"2 sources.*episode.num_sources is 3"):
        _env(dataset, {"episode": {"num_sources": 3}})


def test_ear_height_above_the_ceiling_is_an_error():
    with pytest.raises(savn.ConfigError, match=r"audio.ear_height.*ceiling"):
        savn.make_vector_env(
            {"env": {"sensors": ["audio"], "audio": {"ear_height": 10.0}}}, num_envs=1
        )


# --- bounded input --------------------------------------------------------------------------


def test_huge_scenes_raise_instead_of_aborting():
    with pytest.raises(savn.SceneError, match=r"rooms.*at most 200"):
        savn.scene.shoebox(1e5, 1e5, 3)
    doc = json.loads(savn.scene.shoebox(4, 3, 2.5).to_json())
    doc["rooms"][0]["max"] = [1e5, 3.0]
    with pytest.raises(savn.SceneError, match="at most 200"):
        savn.scene.from_json(json.dumps(doc))
    with pytest.raises(savn.ConfigError, match=r"nav.grid_size.*grid cells"):
        _sim.scene_shoebox(190, 190, 3, grid_size=0.05, agent_radius=0.02)
    doc = json.loads(savn.scene.shoebox(4, 3, 2.5).to_json())
    doc["boxes"] = [dict(label="b", min=[1, 1], max=[1.1, 1.1], height=1, material="wood")] * 5000
    with pytest.raises(savn.SceneError, match=r"boxes.*at most 4096"):
        savn.scene.from_json(json.dumps(doc))


@pytest.mark.parametrize(
    "n, match",
    [(10**7, r"num_envs.*1..=4096.*10000000"), (-1, r"num_envs.*-1"), (2.7, r"num_envs.*2.7")],
)
def test_num_envs_out_of_range_names_the_field(n, match):
    with pytest.raises(savn.SavnError, match=match):
        savn.make_vector_env({"env": POSE}, num_envs=n)
    bank = savn.envs.core_bank(load_config(None), with_clips=False)
    if isinstance(n, int):  # the core's own check (no OverflowError from the conversion)
        with pytest.raises(savn.SavnError, match="num_envs"):
            _sim.BatchSim(json.dumps(POSE), n, bank, np.ones(400, dtype=bool))


def test_render_many_and_audio_renderer_bound_their_output():
    sc = savn.scene.shoebox(4, 3, 2.5)
    cam = savn.vision.Renderer(sc, 64, 64)
    z = np.zeros(10**6)
    with pytest.raises(savn.VisionError, match=r"poses.*1000000 poses.*GiB"):
        cam.render_many(z, z, z)
    with pytest.raises(savn.VisionError, match="max_depth"):
        savn.vision.render(sc, (1, 1, 1.5), 0.0, max_depth=-1)
    clips = np.zeros((1, 16000), dtype=np.float32)
    ar = _sim.AudioRenderer([sc], clips, config_json=json.dumps({"rays": 0, "ism_order": 0}))
    one = np.zeros(1, dtype=np.uint32)
    with pytest.raises(savn.SavnError, match=r"heading.*0..=3, got 7"):
        ar.render(one, one, np.array([7], dtype=np.uint8), one[:, None], one[:, None], one)
    with pytest.raises(savn.SavnError, match=r"heading.*0..=3, got 255"):
        ar.rir(0, 0, 1, 255)


# --- unclear errors -------------------------------------------------------------------------


def test_set_accepts_exponent_numbers():
    cfg = load_config(None, ["train.frames=1e9", "ppo.lr=3e-4"])
    assert cfg.train.frames == 10**9 and isinstance(cfg.train.frames, int)
    assert cfg.ppo.lr == 3e-4
    with pytest.raises(savn.ConfigError, match=r"train.num_envs.*integer.*2.7"):
        load_config(None, ["train.num_envs=2.7"])


def test_config_file_with_a_repeated_key_is_rejected(tmp_path):
    # PyYAML keeps the last of two equal keys silently: the first `ppo:` section's fields
    # would be dropped without a word.
    p = tmp_path / "c.yaml"
    p.write_text("ppo: {entropy_coef: 0.02}\ntrain: {frames: 10}\nppo: {lr: 1.0e-4}\n")
    with pytest.raises(savn.ConfigError, match=r"c.yaml.*duplicate key `ppo`"):
        load_config(p)
    p.write_text("ppo: {lr: 1.0e-4, lr: 2.0e-4}\n")
    with pytest.raises(savn.ConfigError, match=r"duplicate key `lr`"):
        load_config(p)
    p.write_text("ppo: {entropy_coef: 0.02}\ntrain: {frames: 10}\n")
    assert load_config(p).ppo.entropy_coef == 0.02


def _scene_doc():
    return json.loads(savn.scene.shoebox(4, 3, 2.5).to_json())


def test_scene_semantic_errors_name_the_field(tmp_path):
    doc = _scene_doc()
    doc["openings"] = [dict(a=[1.0, 1.0], b=[2.0, 1.0], height=2.0, material="wood")]
    with pytest.raises(savn.SceneError, match=r"openings\[0\].*lies on no wall"):
        savn.scene.from_json(json.dumps(doc))
    doc = _scene_doc()
    doc["openings"] = [dict(a=[1.0, 0.0], b=[2.0, 0.0], height=2.0, material="wood")]
    savn.scene.from_json(json.dumps(doc))  # a door in the south wall is fine
    doc = _scene_doc()
    doc["openings"] = [dict(a=[0.0, 0.0], b=[4.0, 0.0], height=2.0, material="wood")]
    arch = savn.scene.from_json(json.dumps(doc))  # an archway: the whole south wall
    savn.scene.from_json(arch.to_json())  # ... loads back once the wall is split away
    doc = _scene_doc()
    doc["materials"].append(dict(doc["materials"][0]))
    with pytest.raises(savn.SceneError, match=r"materials\[1\].name.*already"):
        savn.scene.from_json(json.dumps(doc))
    doc = _scene_doc()
    doc["rooms"].append(dict(doc["rooms"][0], name="twin", min=[1.0, 1.0]))
    with pytest.raises(savn.SceneError, match=r"rooms\[1\].*overlaps rooms\[0\]"):
        savn.scene.from_json(json.dumps(doc))
    binary = tmp_path / "scene.json"
    binary.write_bytes(bytes(range(256)) * 4)
    with pytest.raises(savn.SceneError, match="not UTF-8"):
        savn.scene.load(binary)


def test_nearest_node_rejects_nan():
    sc = savn.scene.shoebox(4, 3, 2.5)
    with pytest.raises(savn.SavnError, match=r"`x`.*finite"):
        sc.nearest_node(float("nan"), 0.0)
    assert sc.nearest_node(0.0, 0.0) == 0


@pytest.mark.parametrize(
    "argv",
    [
        ["episodes", "generate", "--num", "-5"],
        ["listen", "--steps", "0"],
        ["bench", "nav", "--steps", "0"],
    ],
)
def test_cli_rejects_bad_counts_with_a_usage_error(argv, capsys):
    with pytest.raises(SystemExit) as e:
        cli.main(argv)
    assert e.value.code == 2
    assert "expected an integer >= " in capsys.readouterr().err


def test_cli_errors_are_messages_not_tracebacks(dataset, tmp_path, capsys):
    rc = cli.main(["episodes", "generate", "--split", "val", "--num", "2", "--out", str(tmp_path)])
    assert rc == 1
    assert "savn: error:" in capsys.readouterr().err
    rc = cli.main(["viz", "scene", "--split", "val", "--dataset", str(dataset), "--episode", "999"])
    assert rc == 1
    err = capsys.readouterr().err
    # An --episode is an index or an id (#32): the message names both ranges.
    assert "--episode 999: no such episode index or id" in err and "indices 0..23" in err


# --- closed and shared envs ----------------------------------------------------------------


def test_step_after_close_is_a_clear_error():
    env = savn.make_vector_env({"env": POSE}, num_envs=2)
    env.reset(seed=0)
    env.close()
    with pytest.raises(gym.error.ClosedEnvironmentError, match="closed"):
        env.step(np.zeros(2, dtype=np.int64))
    with pytest.raises(gym.error.ClosedEnvironmentError):
        env.reset(seed=0)
    one = savn.make_env({"env": POSE})
    one.reset(seed=0)
    one.close()
    assert one._vec._sim is None  # released, not left to the garbage collector
    with pytest.raises(gym.error.ClosedEnvironmentError):
        one.reset(seed=0)


def test_one_env_from_several_threads_gives_a_clear_error():
    env = savn.make_vector_env({"env": POSE}, num_envs=4)
    env.reset(seed=0)
    errors: list[BaseException] = []
    barrier = threading.Barrier(3)

    def work():
        barrier.wait()
        for _ in range(200):
            try:
                env.step(np.ones(4, dtype=np.int64))
            except BaseException as e:  # noqa: BLE001
                errors.append(e)

    threads = [threading.Thread(target=work) for _ in range(3)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    # Whether the threads' calls overlapped is up to the scheduler (none may have): every
    # error that did occur is the clear one, never PyO3's "Already borrowed" or a panic.
    bad = [e for e in errors if not (isinstance(e, savn.SavnError) and "two threads" in str(e))]
    assert not bad, bad
    # Deterministically: while one call holds the env, another gets the error.
    assert env._busy.acquire(blocking=False)
    with pytest.raises(savn.SavnError, match="two threads at once"):
        env.step(np.ones(4, dtype=np.int64))
    env._busy.release()
    env.step(np.ones(4, dtype=np.int64))


def test_bench_soak_reports_rss_and_cache(tmp_path, capsys):
    out = tmp_path / "soak.json"
    argv = ["bench", "soak", "--steps", "60", "--every", "20", "--envs", "2", "--out", str(out)]
    assert cli.main([*argv, "--set", "env.sensors=[pose]"]) == 0
    res = json.loads(out.read_text())
    assert [r["env_steps"] for r in res["reports"]] == [20, 40, 60]
    with open("/proc/self/status") as f:  # this process's peak RSS so far
        hwm = next(int(x.split()[1]) * 1024 for x in f if x.startswith("VmHWM:"))
    for r in res["reports"]:
        # This process (interpreter, numpy, the core: > 20 MiB), at most its peak; Linux
        # splits it into what the process holds and mapped files (bakes, libraries), which
        # add up to it (measured at slightly different moments: within 8 MiB).
        assert 20 * 2**20 < r["rss_bytes"] <= hwm
        assert 0 < r["rss_anon_bytes"] < r["rss_bytes"] and r["rss_file_bytes"] > 0
        total = r["rss_anon_bytes"] + r["rss_file_bytes"]
        assert abs(total - r["rss_bytes"]) < 8 * 2**20, r
    assert res["cache_within_budget"]
    assert "RSS drift" in capsys.readouterr().out


LONG_CALL = r"""
import json, sys
import savn
doc = json.loads(savn.scene.shoebox(190, 190, 3).to_json())
mat = doc["walls"][0]["material"]
doc["walls"] += [
    dict(a=[5 + (i % 60) * 3.0, 5 + (i // 60) * 2.5], b=[5.5 + (i % 60) * 3.0, 5 + (i // 60) * 2.5],
         height=2.0, material=mat)
    for i in range(4000)
]
text = json.dumps(doc)
print("go", flush=True)
savn.scene.from_json(text, grid_size=0.2, agent_radius=0.05)  # ~900k cells x 4000 walls
print("finished", flush=True)
"""


# A million rays for 4 s of RIR in a furnished-free 20 x 15 m hall: minutes of ray tracing.
LONG_RIR = r"""
import savn
from savn import acoustics
hall = savn.scene.shoebox(20, 15, 3)
print("go", flush=True)
acoustics.rir(hall, (3, 3, 1.5), (15, 10, 1.5), rays=1_000_000, seconds=4.0)
print("finished", flush=True)
"""


@pytest.mark.parametrize("code", [LONG_CALL, LONG_RIR], ids=["nav-graph", "acoustics-rir"])
def test_ctrl_c_interrupts_a_long_core_call(code):
    """SIGINT during a long core call ends it at the next interrupt check. Measured in the
    child's CPU seconds after the signal, not wall time: on a loaded 2-core machine a child at
    normal priority beside niced-up training gets a few percent of a core (a wall-clock bound
    failed there once while the same child spent well under a CPU second after the signal)."""
    import signal
    import subprocess
    import sys

    p = subprocess.Popen(
        [sys.executable, "-c", code],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        preexec_fn=default_sigint,
    )
    assert p.stdout.readline().strip() == "go"
    while cpu_seconds(p.pid) < 1.0:  # well inside the core call (it needs > 40 CPU s)
        time.sleep(0.05)
    cpu_at_signal = cpu_seconds(p.pid)
    p.send_signal(signal.SIGINT)
    deadline = time.monotonic() + 600
    while True:
        pid, status, usage = os.wait4(p.pid, os.WNOHANG)
        if pid:
            break
        if time.monotonic() > deadline:
            cpu = cpu_seconds(p.pid) - cpu_at_signal
            p.kill()
            pytest.fail(f"no exit 600 s after SIGINT ({cpu:.1f} CPU s spent since)")
        time.sleep(0.05)
    p.returncode = os.waitstatus_to_exitcode(status)
    out, err = p.stdout.read(), p.stderr.read()
    assert "finished" not in out, "the call ended before the signal; make it longer"
    assert "KeyboardInterrupt" in err, err[-2000:]
    assert p.returncode != 0  # -SIGINT: Python re-raises the signal after the traceback
    after = usage.ru_utime + usage.ru_stime - cpu_at_signal
    # Rows of the nav graph check for an interrupt every ~20 ms of CPU, rays of a trace every
    # few ms; interpreter shutdown adds a few hundred ms.
    assert after < 5.0, f"{after:.1f} CPU s between SIGINT and exit"


def test_ctrl_c_during_a_trace_caches_nothing_partial():
    """An AudioRenderer interrupted while tracing a new source: KeyboardInterrupt, and the
    partial trace is not cached (it would be served to every later step)."""
    import signal

    from savn import acoustics

    room = savn.scene.generate("apartment", seed=3)
    clips = np.random.default_rng(1).standard_normal((2, 16000)).astype(np.float32) * 0.1
    args = dict(
        scene=np.zeros(1, np.uint32),
        receiver=np.array([5], np.uint32),
        heading=np.zeros(1, np.uint8),
        source_nodes=np.array([[40, 90]], np.uint32),
        clip_ids=np.array([[0, 1]], np.uint32),
        target=np.zeros(1, np.uint32),
    )
    slow = acoustics.AudioRenderer([room], clips, json.dumps({"rays": 1_000_000}), num_threads=1)

    def interrupted_render() -> dict:
        # Python's own handler, also when pytest runs in a background job (SIGINT ignored).
        old = signal.signal(signal.SIGINT, signal.default_int_handler)
        started = slow.cache_stats()["misses"]
        stop = threading.Event()

        def interrupt_once_tracing():
            # The render has begun once it counted a cache miss (its clip spectrum, then the
            # trace): the signal lands inside the call, however slowly this machine runs it.
            try:
                while not stop.is_set() and slow.cache_stats()["misses"] == started:
                    stop.wait(0.01)
            except BaseException as e:  # noqa: BLE001  (reported below; interrupt anyway)
                watch_errors.append(e)
            if not stop.is_set():
                stop.wait(0.2)  # into the trace (it needs minutes of CPU)
                os.kill(os.getpid(), signal.SIGINT)

        watch_errors: list[BaseException] = []
        watcher = threading.Thread(target=interrupt_once_tracing)
        cpu0 = time.process_time()
        watcher.start()
        try:
            with pytest.raises(KeyboardInterrupt):
                slow.render(**args)  # ~ 6 min of tracing at one core
        finally:
            stop.set()
            watcher.join()
            signal.signal(signal.SIGINT, old)
        assert not watch_errors, watch_errors
        # CPU, not wall, seconds: the interrupt ends the trace within a few ms of its CPU.
        assert time.process_time() - cpu0 < 30
        return slow.cache_stats()

    first = interrupted_render()
    # Had the partial trace been cached, this render would find it and finish at once (the
    # rest is milliseconds) instead of tracing again until the next interrupt.
    second = interrupted_render()
    assert second["entries"] == first["entries"] <= 1  # at most the clip's spectrum
    assert second["used_bytes"] == first["used_bytes"]
    assert second["misses"] > first["misses"]
    # The interpreter and the core go on working after the interrupt.
    few = json.dumps({"rays": 200})
    again = acoustics.AudioRenderer([room], clips, few, num_threads=1).render(**args)
    assert np.all(np.isfinite(again)) and again.max() > 0


@pytest.mark.parametrize("num", [-5, 0, 2.5, 3_000_000])
def test_episode_counts_name_the_field(num, tmp_path):
    with pytest.raises(savn.SavnError, match="`num`"):
        episodes.generate(load_config(None), "val", num, 0, tmp_path / "x.json.gz")
    assert not (tmp_path / "x.json.gz").exists()
