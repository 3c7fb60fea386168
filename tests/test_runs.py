"""Training and evaluation that cannot lie or clobber (#34): a run directory has one owner at a
time, `--resume` continues the run as recorded and refuses what would change it, evaluations
land beside what they evaluate and never replace another's, caches and checkpoints are checked
against the evaluation that reads them, config values are finite and bounded."""

from __future__ import annotations

import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import time

import pytest
import yaml
from conftest import ROOT, tiny_train
from savn.cli import main
from savn.config import load_config
from savn.rl.checkpoint import load_checkpoint

FRAMES_PER_UPDATE = 8 * 2  # TINY_TRAIN: rollout steps x envs
LONG = FRAMES_PER_UPDATE * 100_000  # a budget no test waits for: the winner is stopped


def updates(path) -> list[int]:
    if not path.exists():
        return []
    return [json.loads(x)["update"] for x in path.read_text().splitlines()]


def tiny_yaml(tmp_path, name="tiny.yaml", **sections):
    p = tmp_path / name
    p.write_text(yaml.safe_dump(tiny_train(**sections)))
    return str(p)


def popen_train(args):
    return subprocess.Popen(
        [sys.executable, "-m", "savn", "train", "--no-progress", *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        env={**os.environ, "OMP_NUM_THREADS": "1"},
        cwd=ROOT,
    )


RACE_TIMEOUT = float(os.environ.get("SAVN_TEST_RACE_TIMEOUT", "600"))


def wait_for(cond, procs, what, timeout=RACE_TIMEOUT):
    deadline = time.monotonic() + timeout
    while not cond():
        if time.monotonic() > deadline:
            for p in procs:
                p.kill()
            pytest.fail(f"timed out waiting for {what}")
        time.sleep(0.05)


def race(cmds, run):
    """Starts the commands together; one must be refused naming the other's pid while the
    other trains on. Stops the winner with SIGTERM once it has logged an update past what
    `run` held, and returns (winner index, winner output)."""
    before = len(updates(run / "metrics.jsonl"))
    procs = [popen_train(c) for c in cmds]
    try:
        wait_for(lambda: any(p.poll() is not None for p in procs), procs, "a trainer to end")
        loser = next(i for i, p in enumerate(procs) if p.poll() is not None)
        winner = 1 - loser
        out = procs[loser].communicate()[0]
        assert procs[loser].returncode == 1, out[-3000:]
        assert f"in use by pid {procs[winner].pid} on host" in out, out[-3000:]
        assert "savn train" in out  # the owner's command is named
        wait_for(
            lambda: (
                len(updates(run / "metrics.jsonl")) > before + 1 or procs[winner].poll() is not None
            ),
            procs,
            "the winner's updates",
        )
        procs[winner].send_signal(signal.SIGTERM)
        w_out = procs[winner].communicate(timeout=600)[0]
        assert procs[winner].returncode == 0, w_out[-3000:]
        assert "stopped by SIGTERM" in w_out, w_out[-3000:]
        return winner, w_out
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
                p.wait()


def test_two_trainers_on_one_run_directory_one_refused_then_two_resumes(tmp_path):
    """Failed before #34: both trainers exited 0, metrics.jsonl held every update twice and
    config.yaml was one run's while the checkpoints were the other's."""
    cfg = tiny_yaml(tmp_path, train={"frames": LONG})
    run = tmp_path / "run"
    cmds = [["--config", cfg, "--run-dir", str(run), "--seed", str(s)] for s in (3, 4)]
    winner, _ = race(cmds, run)
    seed = (3, 4)[winner]
    got = updates(run / "metrics.jsonl")
    assert got == list(range(1, len(got) + 1))  # the winner's updates, each once
    assert yaml.safe_load((run / "config.yaml").read_text())["train"]["seed"] == seed
    ck = load_checkpoint(run / "ckpt" / "latest.pt")
    assert ck["config"]["train"]["seed"] == seed and ck["update"] == got[-1]
    assert (run / ".lock").read_text() == ""  # released

    # Two resumes started together: one refused, the other continues the run.
    cmds = [["--resume", "--run-dir", str(run), "--frames", str(LONG)] for _ in range(2)]
    race(cmds, run)
    got2 = updates(run / "metrics.jsonl")
    assert got2 == list(range(1, len(got2) + 1)) and len(got2) > len(got)
    assert not list((run / "ckpt").glob(".*.tmp-*"))
    assert load_checkpoint(run / "ckpt" / "latest.pt")["update"] == got2[-1]


def test_stale_lock_of_a_dead_process_is_named_and_taken_over(tmp_path, capsys):
    """Failed before #34: no lock at all, so nothing was detected or named."""
    from savn.train import Trainer

    gone = subprocess.run(
        [sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True
    )
    dead = int(gone.stdout)
    run = tmp_path / "run"
    run.mkdir()
    rec = {"pid": dead, "host": socket.gethostname(), "started": "x", "command": "savn train Z"}
    (run / ".lock").write_text(json.dumps(rec))
    capsys.readouterr()
    t = Trainer(load_config(tiny_train()), run, progress=False)
    out = capsys.readouterr().out
    assert f"stale lock of pid {dead} on host" in out and "which has exited" in out, out
    assert "savn train Z" in out
    assert json.loads((run / ".lock").read_text())["pid"] == os.getpid()
    t.close()
    assert (run / ".lock").read_text() == ""


def _train(args, capsys) -> tuple[int, str]:
    capsys.readouterr()
    rc = main(["train", "--no-progress", *args])
    cap = capsys.readouterr()
    return rc, cap.out + cap.err


def test_resume_refuses_flags_and_config_edits_that_change_what_ran(tmp_path, capsys):
    """Failed before #34: every one of these resumes exited 0, the flags and edits ignored."""
    cfg = tiny_yaml(tmp_path, train={"frames": 2 * FRAMES_PER_UPDATE})
    run = tmp_path / "run"
    rc, out = _train(["--config", cfg, "--run-dir", str(run)], capsys)
    assert rc == 0, out
    resume = ["--resume", "--run-dir", str(run)]
    cases = [
        (["--seed", "99"], ["train.seed: ran with 0, asked 99"]),
        (["--device", "cuda"], ["train.device: ran with 'cpu', asked 'cuda'"]),
        (["--setting", "3-unheard"], ["env.episode.num_sources", "sounds.split"]),
        (["--agent", "disentangler"], ["model.agent"]),
        (["--set", "ppo.lr=0.1"], ["ppo.lr: ran with 0.00025, asked 0.1"]),
        (["--set", "bogus.key=1"], ["config `bogus`: unknown key"]),
        (["--config", str(tmp_path / "nonexistent.yaml")], ["nonexistent.yaml: not found"]),
    ]
    config_yaml = (run / "config.yaml").read_text()
    for flags, names in cases:
        rc, out = _train([*resume, *flags], capsys)
        assert rc == 1, (flags, out)
        for n in names:
            assert n in out, (flags, out)
    # An edit of config.yaml that changes what ran.
    d = yaml.safe_load(config_yaml)
    d["ppo"]["lr"] = 0.5
    d["model"]["hidden_size"] = 32
    (run / "config.yaml").write_text(yaml.safe_dump(d))
    rc, out = _train(resume, capsys)
    assert rc == 1 and "config.yaml" in out and "ppo.lr" in out and "model.hidden_size" in out
    (run / "config.yaml").write_text(config_yaml)
    # Another agent's checkpoint copied into the run directory.
    other = tmp_path / "other"
    rc, out = _train(["--config", cfg, "--run-dir", str(other), "--agent", "disentangler"], capsys)
    assert rc == 0, out
    shutil.copy(run / "ckpt" / "latest.pt", tmp_path / "mine.pt")
    shutil.copy(other / "ckpt" / "latest.pt", run / "ckpt" / "latest.pt")
    rc, out = _train(resume, capsys)
    assert rc == 1 and "model.agent: ran with 'disentangler', asked 'avnav-label'" in out, out
    shutil.copy(tmp_path / "mine.pt", run / "ckpt" / "latest.pt")
    assert updates(run / "metrics.jsonl") == [1, 2]  # nothing was run by the refused resumes
    # What a resume may change: budget, cadence, threads (with the run's own config file).
    more = ["--frames", str(4 * FRAMES_PER_UPDATE), "--set", "train.checkpoint_every=2"]
    rc, out = _train([*resume, "--config", cfg, *more, "--set", "train.torch_threads=1"], capsys)
    assert rc == 0, out
    assert updates(run / "metrics.jsonl") == [1, 2, 3, 4]
    rec = yaml.safe_load((run / "config.yaml").read_text())["train"]
    assert rec["frames"] == 4 * FRAMES_PER_UPDATE and rec["checkpoint_every"] == 2
    assert load_checkpoint(run / "ckpt" / "latest.pt")["config"]["train"]["frames"] == 64


@pytest.mark.parametrize("checkpoint_every", [1, 0])
def test_a_run_failed_on_a_field_only_validation_read_resumes_repaired(
    tmp_path, capsys, checkpoint_every
):
    """train.eval_episodes past the dataset limit fails at the first validation only. Failed
    before #34: the resume ignored the repaired --set (and failed again), and with no checkpoint
    yet the run could be neither resumed nor started again in its directory."""
    cfg = tiny_yaml(tmp_path, train={"frames": 4 * FRAMES_PER_UPDATE})
    run = tmp_path / "run"
    bad = ["--set", "train.eval_every=2", "--set", "train.eval_episodes=3000000"]
    bad += ["--set", f"train.checkpoint_every={checkpoint_every}"]
    rc, out = _train(["--config", cfg, "--run-dir", str(run), *bad], capsys)
    assert rc == 1 and "expected an integer in 1..=2000000, got 3000000" in out, out
    assert updates(run / "metrics.jsonl") == [1, 2]
    rc, out = _train(["--resume", "--run-dir", str(run), "--set", "train.eval_episodes=2"], capsys)
    assert rc == 0, out
    if not checkpoint_every:
        assert "no checkpoint yet; the run starts again from update 0" in out
    assert updates(run / "metrics.jsonl") == [1, 2, 3, 4]
    assert updates(run / "eval.jsonl") == [2, 4]
    assert yaml.safe_load((run / "config.yaml").read_text())["train"]["eval_episodes"] == 2


def test_resume_changeable_fields_are_listed_in_help_and_limits(capsys):
    """Failed before #34 (no such list)."""
    from savn.resume import CHANGEABLE

    with pytest.raises(SystemExit):
        main(["train", "--help"])
    helptext = " ".join(capsys.readouterr().out.split())
    limits = (ROOT / "docs" / "limits.md").read_text()
    for k in CHANGEABLE:
        assert k in helptext and f"`{k}`" in limits, k


@pytest.mark.parametrize(
    "override, field",
    [
        ("ppo.lr=.inf", "ppo.lr"),
        ("ppo.entropy_coef=.inf", "ppo.entropy_coef"),
        ("model.alpha=.inf", "model.alpha"),
        ("ppo.value_coef=.nan", "ppo.value_coef"),
        ("train.max_minutes=-.inf", "train.max_minutes"),
    ],
)
def test_non_finite_config_values_are_named(override, field):
    """Failed before #34: an inf lr, entropy_coef or alpha was accepted (failing later with no
    field named); nan and -inf were refused but not as non-finite."""
    from savn import ConfigError

    with pytest.raises(ConfigError, match=rf"config `{field}`: expected a finite number"):
        load_config(None, [override])


@pytest.mark.parametrize(
    "text, match",
    [
        ("ppo: []\n", r"config `ppo`: expected a mapping \(a section\), got list"),
        ("model: null\n", r"config `model`: expected a mapping \(a section\), got null"),
        ("env: null\n", r"config `env`: expected a mapping \(a section\), got null"),
        ("run_dir: [1, 2]\n", r"config `run_dir`: expected a string"),
        ("train: {eval_every: 5, eval_episodes: 0}\n", r"config `train.eval_episodes`"),
    ],
)
def test_section_types_are_exact(tmp_path, text, match):
    """Failed before #34: `ppo: []` and `model: null` were taken as {}, `run_dir: [1, 2]`
    named a folder `[1, 2]`, eval_episodes 0 with validation on failed at the first validation."""
    from savn import ConfigError

    p = tmp_path / "c.yaml"
    p.write_text(text)
    with pytest.raises(ConfigError, match=match):
        load_config(p)


def test_yaml_alias_bomb_is_refused_before_expansion(tmp_path):
    """Nine levels of ten aliases: 10^9 values from ~1 KB. Failed before #34: PyYAML expanded
    it (tens of seconds and gigabytes, then a MemoryError whose message formats the value)."""
    from savn import ConfigError

    lines = ["a0: &a0 [x, x, x, x, x, x, x, x, x, x]"]
    for i in range(1, 10):
        lines.append(f"a{i}: &a{i} [" + ", ".join([f"*a{i - 1}"] * 10) + "]")
    lines.append("run_dir: *a9")
    p = tmp_path / "bomb.yaml"
    p.write_text("\n".join(lines) + "\n")
    assert p.stat().st_size < 1500
    t0 = time.perf_counter()
    with pytest.raises(ConfigError, match="alias bomb") as e:
        load_config(p)
    assert time.perf_counter() - t0 < 5.0  # counted, not expanded (a few ms here)
    assert len(str(e.value)) < 400
    # The same bound on a --set value; a recursive alias is refused too.
    with pytest.raises(ConfigError, match="alias bomb"):
        load_config(None, ["run_dir=" + "{" + ", ".join(lines).replace(": ", ": ") + "}"])
    p.write_text("run_dir: &r [*r]\n")
    with pytest.raises(ConfigError, match="refers to itself"):
        load_config(p)


def _eval(args, capsys) -> tuple[int, str]:
    capsys.readouterr()
    rc = main(["eval", "--no-progress", "--split", "val", "--episodes", "2", "--envs", "2", *args])
    cap = capsys.readouterr()
    return rc, cap.out + cap.err


@pytest.fixture(scope="module")
def two_runs(tmp_path_factory):
    """Two tiny trained runs (seeds 0 and 1), one update each."""
    d = tmp_path_factory.mktemp("runs")
    cfg = d / "tiny.yaml"
    cfg.write_text(yaml.safe_dump(tiny_train(train={"frames": FRAMES_PER_UPDATE})))
    for name, seed in (("a", 0), ("b", 1)):
        args = ["train", "--no-progress", "--config", str(cfg), "--run-dir", str(d / name)]
        assert main([*args, "--seed", str(seed)]) == 0
    return d


def test_eval_writes_beside_the_run_and_never_replaces_another_summary(
    two_runs, tmp_path, capsys, monkeypatch
):
    """Failed before #34: both summaries went to <cwd>/runs/default/eval/avnav-label-val.json,
    the second replacing the first (rc 0), and no summary named its checkpoint's hash."""
    import hashlib

    monkeypatch.chdir(tmp_path)
    a, b = two_runs / "a", two_runs / "b"
    name = "avnav-label-val-2src-heard-synth.json"
    for run in (a, b):
        rc, out = _eval(["--checkpoint", str(run)], capsys)
        assert rc == 0, out
    assert not (tmp_path / "runs").exists()  # nothing outside the runs
    sa = json.loads((a / "eval" / name).read_text())
    sb = json.loads((b / "eval" / name).read_text())
    sha = hashlib.sha256((a / "ckpt" / "latest.pt").read_bytes()).hexdigest()
    assert sa["checkpoint_sha256"] == sha != sb["checkpoint_sha256"]
    assert sa["settings"]["model"]["agent"] == "avnav-label"
    assert sa["settings"]["env"]["episode"]["num_sources"] == 2
    assert sa["settings"]["sounds"] == {"bank": "synth", "path": None, "split": "heard", "seed": 0}
    assert sa["dataset"] == sb["dataset"] and sa["dataset_key"]["split"] == "val"
    assert (a / "eval" / name.replace(".json", ".jsonl")).is_file()
    # A checkpoint file: the summary lands next to it.
    rc, out = _eval(["--checkpoint", str(a / "ckpt" / "latest.pt")], capsys)
    assert rc == 0 and (a / "ckpt" / f"latest.{name}").is_file(), out
    # One --json path for two checkpoints: the second refused, then replaced with --force.
    rc, out = _eval(["--checkpoint", str(a), "--json", "s.json"], capsys)
    assert rc == 0, out
    before = (tmp_path / "s.json").read_text()
    rc, out = _eval(["--checkpoint", str(b), "--json", "s.json"], capsys)
    assert rc == 1 and "holds an evaluation of another checkpoint" in out, out
    assert "checkpoint_sha256" in out, out
    assert (tmp_path / "s.json").read_text() == before
    rc, out = _eval(["--checkpoint", str(a), "--json", "s.json", "--episodes", "3"], capsys)
    assert rc == 1 and "episodes: 2 there, 3 here" in out, out
    rc, out = _eval(["--checkpoint", str(b), "--json", "s.json", "--force"], capsys)
    assert rc == 0, out
    assert (
        json.loads((tmp_path / "s.json").read_text())["checkpoint_sha256"]
        == sb["checkpoint_sha256"]
    )
    # The same evaluation again replaces its own summary.
    rc, out = _eval(["--checkpoint", str(a)], capsys)
    assert rc == 0, out


def test_checkpoint_sounds_are_checked_against_the_evaluation(two_runs, tmp_path, capsys):
    """Failed before #34: an agent trained on the heard split (or on another bank) evaluated as
    unheard (or on this bank) with rc 0."""
    a = str(two_runs / "a")
    out_json = str(tmp_path / "x.json")
    rc, out = _eval(["--checkpoint", a, "--sounds", "unheard", "--json", out_json], capsys)
    assert rc == 1 and "trained with sounds.split 'heard'" in out, out
    rc, out = _eval(["--checkpoint", a, "--set", "sounds.seed=5", "--json", out_json], capsys)
    assert rc == 1 and "trained on the sound bank 'synth'" in out, out
    assert not (tmp_path / "x.json").exists()


def test_eval_set_cache_is_keyed_by_every_field_of_its_content(tmp_path, capsys):
    """Failed before #34: sounds.seed and env.episode.min_spacing were not in the cache's name
    and nothing was checked on load, so another config's episodes were replayed."""
    import gzip

    from savn import episodes as datasets
    from savn.evaluate import eval_dataset

    base = load_config(tiny_train())
    paths = {}
    for label, over in [
        ("base", []),
        ("sounds.seed", ["sounds.seed=5"]),
        ("min_spacing", ["env.episode.min_spacing=2.5"]),
        ("scenes.kinds", ["env.scenes.kinds=[hotel]"]),
    ]:
        cfg = load_config(tiny_train(), over)
        paths[label] = eval_dataset(cfg, "val", 3, 0, tmp_path)
    assert len(set(paths.values())) == len(paths), paths
    assert datasets.load(paths["min_spacing"])["min_spacing"] == 2.5
    # A cached file whose content is another config's is noticed on load and replaced.
    good = paths["base"].read_bytes()
    paths["base"].write_bytes(paths["min_spacing"].read_bytes())
    capsys.readouterr()
    assert eval_dataset(base, "val", 3, 0, tmp_path) == paths["base"]
    assert "min_spacing 2.5 (want 1.5)" in capsys.readouterr().out
    assert gzip.decompress(paths["base"].read_bytes()) == gzip.decompress(good)


def test_non_finite_update_stops_the_run_at_that_update_keeping_the_last_checkpoint(tmp_path):
    """Failed before #34: with ppo.value_coef at 1e38 the run went on with inf gradient norms
    and NaN weights, saving them as its latest checkpoint."""
    from savn.train import Trainer, TrainingDiverged

    t = Trainer(load_config(tiny_train(train={"frames": 64})), tmp_path / "run", progress=False)
    t.run(max_updates=2)
    good = load_checkpoint(tmp_path / "run" / "ckpt" / "latest.pt")
    assert good["update"] == 2
    t.cfg.ppo.value_coef = 1e38  # the PPO reads its coefficients from the run's config
    with pytest.raises(TrainingDiverged, match=r"update 3: non-finite .*grad_norm") as e:
        t.run()
    assert "ppo.value_coef = 1e+38" in str(e.value) and "latest.pt is kept" in str(e.value)
    after = load_checkpoint(tmp_path / "run" / "ckpt" / "latest.pt")
    assert after["update"] == 2
    for k, v in good["model"].items():
        assert (after["model"][k] == v).all(), k
    assert updates(tmp_path / "run" / "metrics.jsonl") == [1, 2]
    t.close()


def test_non_finite_observations_stop_the_run_naming_them(tmp_path):
    """A bank scaled by 1e30 (finite clips) gives inf spectrograms. Failed before #34: a
    torch multinomial RuntimeError with nothing named."""
    from savn.sounds import synth_bank
    from savn.sounds.bank import Bank
    from savn.train import Trainer, TrainingDiverged

    b = synth_bank(per_class=2)
    loud = Bank(b.clips * 1e30, b.class_ids, b.classes, b.meta, name="loud")
    loud.save(tmp_path / "loud")
    cfg = load_config(tiny_train(sounds={"bank": str(tmp_path / "loud")}))
    t = Trainer(cfg, tmp_path / "run", progress=False)
    with pytest.raises(TrainingDiverged, match=r"update 1: non-finite observation\(s\) audio"):
        t.train_update()
    t.close()


def _summary(path, agent="disentangler", spl=0.1, **extra):
    d = {
        "agent": agent,
        "privileged": False,
        "episodes": 10,
        "spl": spl,
        "success": 0.2,
        "sna": 0.05,
        "num_sources": 2,
        "sounds": {"bank": "synth", "split": "heard"},
        "split": "test",
        "seed": 0,
        "greedy": False,
        **extra,
    }
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(d))
    return path


def test_table_groups_by_checkpoint_split_and_greedy_and_names_what_it_skips(tmp_path, capsys):
    """Failed before #34: a truncated summary was skipped silently, `num_sources: null` was a
    TypeError, one file passed twice or val + test + greedy summaries of one checkpoint were
    averaged as seeds."""
    from savn import table

    e = tmp_path / "e"
    _summary(e / "s0.json", checkpoint_sha256="aa", spl=0.1)
    _summary(e / "s1.json", checkpoint_sha256="bb", spl=0.3)
    (e / "cut.json").write_text(_summary(tmp_path / "x.json").read_text()[:40])
    _summary(e / "nulls.json", num_sources=None)
    rc = main(["table", str(e)])
    err = capsys.readouterr().err
    assert rc == 0
    assert f"skipped {e / 'cut.json'}: not valid JSON" in err, err
    assert f"skipped {e / 'nulls.json'}: field `num_sources`: expected a positive" in err, err
    assert main(["table", str(e / "nulls.json")]) == 1
    assert "field `num_sources`" in capsys.readouterr().err
    # One file twice.
    assert main(["table", str(e / "s0.json"), str(e / "s0.json")]) == 1
    assert "given twice" in capsys.readouterr().err
    # The same checkpoint evaluated on val, on test and greedily: three rows, none averaged.
    f = tmp_path / "f"
    _summary(f / "val.json", checkpoint_sha256="aa", split="val", spl=0.2)
    _summary(f / "test.json", checkpoint_sha256="aa", split="test", spl=0.4)
    _summary(f / "greedy.json", checkpoint_sha256="aa", greedy=True, spl=0.6)
    agg = table.aggregate(table.collect([f]))
    assert sorted(agg) == [
        "disentangler [test, synth, greedy]",
        "disentangler [test, synth, sampled]",
        "disentangler [val, synth, sampled]",
    ]
    for row in agg.values():
        assert row["2-heard"]["spl"][2] == 1  # one summary per cell
    # Two evaluation seeds of one checkpoint are not two seeds of training.
    _summary(f / "test-seed1.json", checkpoint_sha256="aa", split="test", seed=1, spl=0.5)
    with pytest.raises(table.TableError, match="one checkpoint sha256 .aa. .* twice"):
        table.aggregate(table.collect([f]))
    # Two checkpoints (seeds of training) average.
    agg = table.aggregate(table.collect([e / "s0.json", e / "s1.json"]))
    m, sd, n = agg["disentangler"]["2-heard"]["spl"]
    assert n == 2 and m == pytest.approx(20.0)


def test_reproduce_does_not_count_an_empty_summary_as_done(tmp_path, capsys):
    """Failed before #34: a baseline summary holding `{}` was "done" for `savn reproduce`
    forever (and the table then failed on it)."""
    cfg = tiny_yaml(tmp_path)
    argv = ["reproduce", "--config", cfg, "--frames", "16", "--seeds", "1", "--settings"]
    argv += ["2-heard", "--agents", "forward-perfect-stop", "--episodes", "2"]
    argv += ["--out", str(tmp_path / "o"), "--no-progress"]
    assert main(argv) == 0
    (s,) = (tmp_path / "o" / "eval").rglob("forward-perfect-stop-seed0.json")
    s.write_text("{}")
    capsys.readouterr()
    assert main(argv) == 0
    assert "already done" not in capsys.readouterr().out
    from savn.table import valid_summary

    assert valid_summary(json.loads(s.read_text()))
    assert not valid_summary({}) and not valid_summary(None)


def test_eval_names_what_a_checkpoint_needs_instead_of_a_traceback(tmp_path, capsys):
    """Failed before #34: a --config lacking the depth sensor the checkpoint reads was a
    KeyError: 'depth', `--set env.vision.width=32` a torch RuntimeError, and a bank with its
    classes reversed passed with rc 0."""
    from savn.sounds import CLASSES, synth_bank
    from savn.sounds.bank import Bank

    env = {**tiny_train()["env"], "sensors": ["depth", "audio"]}
    cfg = tiny_yaml(
        tmp_path, model={"visual": ["depth"]}, env=env, train={"frames": FRAMES_PER_UPDATE}
    )
    run = tmp_path / "run"
    rc, out = _train(["--config", cfg, "--run-dir", str(run)], capsys)
    assert rc == 0, out
    audio_only = tiny_yaml(tmp_path, "audio.yaml")
    rc, out = _eval(["--checkpoint", str(run), "--config", audio_only], capsys)
    assert rc == 0, out  # the run's sensors are added to the evaluation's
    x = ["--json", str(tmp_path / "x.json")]
    rc, out = _eval(["--checkpoint", str(run), "--set", "env.vision.width=32", *x], capsys)
    assert rc == 1 and "trained on `depth` observations of shape" in out, out
    assert "env.vision" in out
    b = synth_bank(per_class=2)
    meta = [{k: v for k, v in m.items() if k != "class"} for m in b.meta]
    rev = Bank(b.clips, len(CLASSES) - 1 - b.class_ids, list(reversed(CLASSES)), meta, name="rev")
    rev.save(tmp_path / "rev")
    rev_bank = f"sounds.bank={tmp_path / 'rev'}"
    rc, out = _eval(["--checkpoint", str(run), "--set", rev_bank, *x], capsys)
    assert rc == 1 and "trained on the classes" in out, out


def test_resume_of_a_run_recorded_before_a_field_existed(tmp_path, capsys):
    """A checkpoint written before a config field was added lacks it: it ran at the field's
    default, so a resume is not refused for it."""
    from savn.rl.checkpoint import save_atomic

    cfg = tiny_yaml(tmp_path, train={"frames": FRAMES_PER_UPDATE})
    run = tmp_path / "run"
    rc, out = _train(["--config", cfg, "--run-dir", str(run)], capsys)
    assert rc == 0, out
    for name in ("latest.pt", "config.yaml"):
        p = run / ("ckpt" if name.endswith(".pt") else "") / name
        if name.endswith(".pt"):
            ck = load_checkpoint(p)
            del ck["config"]["ppo"]["stop_coef"], ck["config"]["model"]["goal_coef"]
            save_atomic(p, ck)
        else:
            d = yaml.safe_load(p.read_text())
            del d["ppo"]["stop_coef"], d["model"]["goal_coef"]
            p.write_text(yaml.safe_dump(d))
    rc, out = _train(["--resume", "--run-dir", str(run), "--frames", "32"], capsys)
    assert rc == 0, out
    assert updates(run / "metrics.jsonl") == [1, 2]
