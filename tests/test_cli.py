"""The `savn` command: help, episodes, scene pictures, the nav benchmark, error exits."""

import json

import pytest
from conftest import run_savn
from savn.cli import main


def test_help_everywhere(capsys):
    for args in (
        ["--help"],
        ["episodes", "generate", "--help"],
        ["viz", "scene", "--help"],
        ["bench", "nav", "--help"],
    ):
        try:
            main(args)
        except SystemExit as e:
            assert e.code == 0
        assert "usage" in capsys.readouterr().out


def test_generate_show_and_viz(tmp_path):
    out = tmp_path / "ep.json.gz"
    r = run_savn(
        [
            "episodes",
            "generate",
            "--split",
            "val",
            "--num",
            "300",
            "--sources",
            "3",
            "--seed",
            "2",
            "--out",
            str(out),
        ]
    )
    assert r.returncode == 0, r.stderr
    assert "wrote 300 episodes" in r.stdout and out.exists()
    r = run_savn(["episodes", "show", str(out), "--index", "5"])
    assert r.returncode == 0, r.stderr
    assert "300 episodes" in r.stdout and "3 sources" in r.stdout
    png = tmp_path / "scene.png"
    r = run_savn(["viz", "scene", "--split", "val", "--dataset", str(out), "--out", str(png)])
    assert r.returncode == 0, r.stderr
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 20_000


def test_bench_nav_writes_json(tmp_path):
    import time

    out = tmp_path / "nav.json"
    argv = ["bench", "nav", "--envs", "4", "--steps", "50", "--threads", "1,2", "--out", str(out)]
    t0 = time.perf_counter()
    assert main(argv) == 0
    wall = time.perf_counter() - t0
    res = json.loads(out.read_text())["results"]
    assert [r["threads"] for r in res] == [1, 2]
    for r in res:
        assert r["envs"] == 4 and r["batch_steps"] == 50
        assert r["env_steps_per_s"] == pytest.approx(4 * r["batch_steps_per_s"])
        # Each timed loop lies inside the command's own run: its rate is at least the steps
        # over the whole command's wall time.
        assert r["batch_steps_per_s"] >= 50 / wall
        _check_rss(r["rss_bytes"])


def _check_rss(rss: int) -> None:
    """A resident set size of this process: at least the interpreter with numpy and the core
    loaded (> 20 MiB), at most its peak so far (VmHWM)."""
    with open("/proc/self/status") as f:
        hwm = next(int(x.split()[1]) * 1024 for x in f if x.startswith("VmHWM:"))
    assert 20 * 2**20 < rss <= hwm


def test_bench_env_reports_the_three_regimes_and_the_numpy_reference(tmp_path):
    out = tmp_path / "env.json"
    argv = ["bench", "env", "--envs", "2", "--steps", "6", "--sensors", "audio"]
    argv += ["--sources", "2", "--ref-steps", "2", "--set", "env.audio.rays=50"]
    import time

    t0 = time.perf_counter()
    assert main([*argv, "--out", str(out)]) == 0
    wall = time.perf_counter() - t0
    doc = json.loads(out.read_text())
    assert [r["regime"] for r in doc["results"]] == ["random", "stop-150", "warm"]
    assert doc["numpy_audio_steps_per_s"] >= 2 / wall  # 2 reference steps inside the command
    for r in doc["results"]:
        assert r["sensors"] == ["audio"] and r["batch_steps"] == 6
        assert r["env_steps_per_s"] == pytest.approx(2 * r["batch_steps_per_s"])
        assert r["batch_steps_per_s"] >= 6 / wall
        _check_rss(r["rss_bytes"])
        assert r["ratio_to_numpy_audio"] == r["env_steps_per_s"] / doc["numpy_audio_steps_per_s"]


def test_errors_exit_1_with_message(tmp_path):
    r = run_savn(
        [
            "episodes",
            "generate",
            "--set",
            "env.episode.num_sourcez=3",
            "--out",
            str(tmp_path / "x.json.gz"),
        ]
    )
    assert r.returncode == 1 and "num_sourcez" in r.stderr and "Traceback" not in r.stderr
    r = run_savn(["episodes", "show", str(tmp_path / "none.json.gz")])
    assert r.returncode == 1 and "none.json.gz" in r.stderr
    r = run_savn(
        [
            "episodes",
            "generate",
            "--num",
            "5",
            "--sources",
            "3",
            "--set",
            "env.episode.min_spacing=40",
            "--out",
            str(tmp_path / "y.json.gz"),
        ]
    )
    assert r.returncode == 1 and "min_spacing" in r.stderr
    assert not (tmp_path / "y.json.gz").exists()
