"""`savn train`, `savn eval`, `savn pretrain-extractor`, `savn bench train`."""

from __future__ import annotations

import json
import time
from pathlib import Path

from savn.commands import add_config_args, config_from_args, positive_int

SETTINGS = {
    # The report's four settings: (sources, sound split).
    "2-heard": (2, "heard"),
    "2-unheard": (2, "unheard"),
    "3-heard": (3, "heard"),
    "3-unheard": (3, "unheard"),
}


def setting_overrides(setting: str | None) -> list[str]:
    if setting is None:
        return []
    from savn import ConfigError

    if setting not in SETTINGS:
        raise ConfigError(
            f"--setting {setting!r}: expected one of {', '.join(SETTINGS)} (sources-sounds)"
        )
    n, split = SETTINGS[setting]
    return [f"env.episode.num_sources={n}", f"sounds.split={split}"]


def _add_setting(p) -> None:
    p.add_argument(
        "--setting",
        choices=list(SETTINGS),
        default=None,
        help="one of the report's settings: sets env.episode.num_sources and sounds.split",
    )


def register(groups) -> None:
    from savn.agent_names import AGENT_NAMES as AGENTS
    from savn.agent_names import BASELINE_NAMES as BASELINES

    top = groups["top"]
    p = top.add_parser(
        "train",
        help="train an agent with PPO (one run directory)",
        description="Train a learned agent with the recurrent PPO. The frame budget is "
        "train.frames; outputs (resolved config, JSONL + TensorBoard logs, checkpoints) go to "
        "--run-dir (default: run_dir of the config).",
    )
    add_config_args(p)
    _add_setting(p)
    p.add_argument("--agent", choices=AGENTS, default=None, help="agent (default: model.agent)")
    p.add_argument("--run-dir", default=None, help="run directory (default: config run_dir)")
    from savn.resume import HELP as RESUME_HELP

    p.add_argument("--resume", action="store_true", help=RESUME_HELP)
    p.add_argument("--device", default=None, help="auto | cpu | cuda[:N] (default train.device)")
    p.add_argument("--frames", type=int, default=None, help="frame budget (train.frames)")
    p.add_argument("--seed", type=int, default=None, help="training seed (train.seed)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_train)

    p = top.add_parser(
        "eval",
        help="evaluate an agent: SR, SPL, SNA on a split",
        description="Evaluate a checkpoint (or a run directory: its best checkpoint and its "
        "config) or a baseline on a split; every episode of the evaluation set is played "
        "exactly once. Writes a summary JSON and per-episode JSONL beside it whose rows hold "
        "the metrics, the actions and the poses ([node, x, y, heading] before each action and "
        "after the last), for `savn viz trajectory` and `savn viz failures`.",
    )
    add_config_args(p)
    _add_setting(p)
    g = p.add_mutually_exclusive_group(required=True)
    g.add_argument("--checkpoint", default=None, help="policy checkpoint or run directory")
    g.add_argument(
        "--agent",
        choices=list(BASELINES),
        default=None,
        help="a baseline by name (learned agents: --checkpoint)",
    )
    p.add_argument("--split", choices=["train", "val", "test"], default=None)
    p.add_argument("--episodes", type=positive_int, default=None, help="episodes (eval.episodes)")
    p.add_argument("--sources", type=positive_int, default=None, help="sources per episode")
    p.add_argument("--sounds", choices=["heard", "unheard"], default=None, help="sound split")
    p.add_argument("--seed", type=int, default=None, help="evaluation seed (eval.seed)")
    p.add_argument("--greedy", action="store_true", help="argmax actions (default: sampled)")
    p.add_argument("--envs", type=positive_int, default=None, help="parallel envs (eval.num_envs)")
    p.add_argument("--device", default="auto", help="auto | cpu | cuda[:N] (default auto)")
    p.add_argument(
        "--json",
        default=None,
        help="summary JSON path (default: beside what is evaluated: RUN/eval/AGENT-SPLIT-"
        "NSRC-SOUNDS-BANK[-greedy].json for a run directory, CKPT.AGENT-SPLIT-...json next to "
        "a checkpoint file, RUN_DIR/eval/... of the config for a baseline)",
    )
    p.add_argument(
        "--force",
        action="store_true",
        help="replace a summary of another checkpoint or other settings at that path",
    )
    p.add_argument("--no-progress", action="store_true")
    p.set_defaults(func=cmd_eval)

    p = top.add_parser(
        "pretrain-extractor",
        help="pre-train the U-Net target extractor",
        description="Build a mixture / clean-target spectrogram dataset from random receiver "
        "poses and 2-3 sources (1.5 m rule) on the train scenes (val from val scenes) with the "
        "Rust core, train the class-conditional U-Net with MSE, report it against the "
        "'estimate = mixture' and best-constant-mask baselines, and save the checkpoint.",
    )
    add_config_args(p)
    _add_setting(p)
    p.add_argument("--out", "-o", default=None, help="output folder (default RUN_DIR/extractor)")
    p.add_argument("--device", default="auto")
    p.add_argument("--no-progress", action="store_true")
    p.set_defaults(func=cmd_pretrain)

    p = groups["viz"].add_parser(
        "curves",
        help="learning curves of training runs (PNG)",
        description="Reward, SR, SPL and Stop share vs frames for one or more run "
        "directories, with their validation points.",
    )
    p.add_argument("runs", nargs="+", help="run directories")
    p.add_argument("--labels", nargs="*", default=None, help="legend labels, one per run")
    p.add_argument("--out", "-o", default="curves.png", help="PNG path")
    p.set_defaults(func=cmd_viz_curves)

    p = groups["bench"].add_parser(
        "train",
        help="end-to-end training frames/s, env vs learner time",
        description="Run a few PPO updates and report frames/s end to end with the time split "
        "between env steps, action selection, the PPO update and (distributed) the gradient "
        "all-reduce. With --procs 1,2 each count runs under torchrun on this machine, the "
        "cores split between its processes, each process with --envs envs.",
    )
    add_config_args(p)
    p.add_argument("--agent", choices=AGENTS, default="avnav-label")
    p.add_argument("--updates", type=positive_int, default=3, help="measured updates")
    p.add_argument(
        "--warmup",
        type=positive_int,
        default=1,
        help="updates run before the measured ones (first traces, allocations; more of them "
        "warm the RIR cache: the cache misses of the measured updates are reported)",
    )
    p.add_argument("--envs", type=positive_int, default=16, help="envs per process")
    p.add_argument("--device", default="auto")
    p.add_argument(
        "--procs",
        default=None,
        help="comma-separated process counts, e.g. 1,2 (each a torchrun run); default: this "
        "process alone (or the torchrun it runs under)",
    )
    p.add_argument("--out", "-o", default="runs/bench/train.json")
    p.set_defaults(func=cmd_bench_train)


def cmd_train(args) -> int:
    from savn.rl import distributed

    try:
        return _train(args)
    finally:
        distributed.shutdown()


def _train(args) -> int:
    from savn.train import Trainer

    extra = setting_overrides(args.setting)
    if args.agent:
        extra.append(f"model.agent={args.agent}")
    if args.device:
        extra.append(f"train.device={args.device}")
    if args.frames is not None:
        extra.append(f"train.frames={args.frames}")
    if args.seed is not None:
        extra.append(f"train.seed={args.seed}")
    if args.resume:
        if not args.run_dir:
            from savn import ConfigError

            raise ConfigError("--resume needs --run-dir (the run to continue)")
        from savn.resume import ResumeRequest

        # What the resume is asked with: refused where it changes what ran (savn.resume).
        request = ResumeRequest(args.config, [*extra, *args.overrides])
        t = Trainer(None, args.run_dir, resume=True, progress=not args.no_progress, request=request)
    else:
        cfg = config_from_args(args, extra)
        run_dir = args.run_dir or cfg.run_dir
        t = Trainer(cfg, run_dir, progress=not args.no_progress)
    try:
        t0 = time.perf_counter()
        last = t.run()
        dt = time.perf_counter() - t0
    finally:
        t.close()
    if not t.dist.is_main:
        return 0
    if t.stopped_by:
        print(
            f"stopped by {t.stopped_by} at update {t.update} ({t.frames} frames); resumable "
            f"state in {t.run_dir / 'ckpt' / 'latest.pt'}: continue with "
            f"`savn train --resume --run-dir {t.run_dir}`"
        )
        return 0
    print(
        f"trained {t.cfg.model.agent}: {t.frames} frames, {t.update} updates in {dt:.0f} s; "
        f"run directory {t.run_dir}"
    )
    if last:
        print(
            f"  last update: SR {last.get('train/success', 0):.3f}"
            f"  SPL {last.get('train/spl', 0):.3f}"
            f"  stop share {last['train/stop_frac']:.3f}  {last['fps']:.0f} frames/s"
        )
    if t.best_spl >= 0:
        print(f"  best val SPL {t.best_spl:.3f} -> {t.run_dir / 'ckpt' / 'best.pt'}")
    return 0


def eval_config(args):
    """The config and the agent of `savn eval`."""
    from savn.commands import device_arg
    from savn.config import load_config
    from savn.models import BASELINES
    from savn.train import agent_from_checkpoint

    extra = setting_overrides(args.setting)
    if args.sources is not None:
        extra.append(f"env.episode.num_sources={args.sources}")
    if args.sounds is not None:
        extra.append(f"sounds.split={args.sounds}")
    device = device_arg(args.device)
    if args.checkpoint:
        agent, run_cfg = agent_from_checkpoint(args.checkpoint, device)
        base = args.config if args.config else run_cfg
        cfg = load_config(base, [*extra, *args.overrides])
        # The run's sensors are what the agent reads (with --config too: one it lacks would
        # be a KeyError at the first step).
        sensors = list(cfg.env.get("sensors") or [])
        for x in run_cfg.env.get("sensors") or []:
            if x not in sensors:
                sensors.append(x)
        if sensors:
            cfg.env["sensors"] = sensors
        cfg.model = run_cfg.model  # the agent is the checkpoint's, whatever --config says
    else:
        cfg = config_from_args(args, extra)
        agent = BASELINES[args.agent](cfg.eval.seed if args.seed is None else args.seed)
    return cfg, agent, device


def _summary_path(args, cfg, name: str, split: str) -> Path:
    """Where a summary goes without --json: beside what is evaluated."""
    from savn.config import env_value

    bank = Path(str(cfg.sounds.bank)).name or "bank"
    tag = f"{name}-{split}-{env_value(cfg, 'episode.num_sources')}src-{cfg.sounds.split}-{bank}"
    tag += "-greedy" if args.greedy else ""
    if args.checkpoint:
        p = Path(args.checkpoint)
        if p.is_dir():
            return p / "eval" / f"{tag}.json"
        return p.with_name(f"{p.stem}.{tag}.json")
    return Path(cfg.run_dir) / "eval" / f"{tag}.json"


def _file_sha256(path: Path) -> str:
    import hashlib

    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


IDENTITY = ("agent", "checkpoint_sha256", "split", "seed", "episodes", "greedy", "num_envs")


def _check_overwrite(path: Path, identity: dict, force: bool) -> None:
    """Refuses to replace a summary of another checkpoint or settings (unless `force`)."""
    from savn import SavnError

    if force or not path.exists():
        return
    try:
        old = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError):
        old = None
    if not isinstance(old, dict):
        diff = ["it is not a readable summary"]
    else:
        from savn.resume import _flat

        diff = []
        for k, v in identity.items():
            was = old.get(k, "<absent>")
            if was == v:
                continue
            if k == "settings" and isinstance(was, dict):
                a, b = _flat(was), _flat(v)
                keys = sorted(x for x in set(a) | set(b) if a.get(x) != b.get(x))
                diff.append("settings " + ", ".join(keys))
            else:
                diff.append(f"{k}: {was!r} there, {v!r} here")
    if diff:
        raise SavnError(
            f"{path}: holds an evaluation of another checkpoint or other settings ("
            + "; ".join(diff)[:2000]
            + "); pass --force to replace it or --json for another path"
        )


def _check_checkpoint_fits(agent, cfg, env) -> None:
    """A checkpoint's classes, sound bank, sound split and observation shapes against the
    evaluation's (a clear error instead of a wrong result or a torch traceback)."""
    from savn import ConfigError
    from savn.evaluate import bank_identity

    info = getattr(agent, "checkpoint_info", None)
    if info is None:
        return
    where = f"checkpoint {agent.checkpoint_path}"
    if info.get("classes") is not None and list(info["classes"]) != list(env.classes):
        raise ConfigError(
            f"{where}: trained on the classes {info['classes']}, but this evaluation's sound "
            f"bank has {list(env.classes)} (sounds.bank / sounds.path)"
        )
    snd = info.get("sounds")
    if snd:
        b = bank_identity(cfg)
        if snd.get("bank_sha256") != b["sha256"]:
            raise ConfigError(
                f"{where}: trained on the sound bank {snd.get('bank')!r} (sha256 "
                f"{str(snd.get('bank_sha256'))[:12]}...), this evaluation plays {b['name']!r} "
                f"(sha256 {b['sha256'][:12]}...): set sounds.bank / sounds.path / sounds.seed "
                "as in training"
            )
        if snd.get("split") != cfg.sounds.split:
            raise ConfigError(
                f"{where}: trained with sounds.split {snd.get('split')!r}, this evaluation "
                f"says {cfg.sounds.split!r} (--sounds / --setting): an agent trained on "
                "heard clips has heard every clip, one trained on unheard has not"
            )
    from savn.train import obs_shapes

    have = obs_shapes(env)
    for k, shape in (info.get("obs_shapes") or {}).items():
        if k in have and tuple(have[k]) != tuple(shape):
            raise ConfigError(
                f"{where}: trained on `{k}` observations of shape {list(shape)}, this "
                f"evaluation's config gives {list(have[k])} (env.vision / env.audio as in "
                "training)"
            )


def cmd_eval(args) -> int:
    import os

    from savn.evaluate import dataset_key, eval_dataset, eval_env, evaluate
    from savn.fileio import write_json

    cfg, agent, device = eval_config(args)
    split = args.split or cfg.eval.split
    episodes = args.episodes if args.episodes is not None else cfg.eval.episodes
    seed = args.seed if args.seed is not None else cfg.eval.seed
    if episodes < 1:
        from savn import ConfigError

        raise ConfigError(f"--episodes: expected a positive number, got {episodes}")
    name = agent.name
    out_json = Path(args.json) if args.json else _summary_path(args, cfg, name, split)
    ckpt = getattr(agent, "checkpoint_path", None)
    num_envs = min(args.envs or cfg.eval.num_envs, episodes)
    key = dataset_key(cfg, split, episodes, seed)
    identity = {
        "agent": name,
        "checkpoint_sha256": _file_sha256(ckpt) if ckpt is not None else None,
        "split": split,
        "seed": seed,
        "episodes": episodes,
        "greedy": bool(args.greedy),
        "num_envs": num_envs,
        "dataset": key["hash"],
        # What the evaluation reads besides the fields above (its env, sounds, agent).
        "settings": json.loads(
            json.dumps({k: v for k, v in cfg.to_dict().items() if k in ("env", "sounds", "model")})
        ),
    }
    _check_overwrite(out_json, identity, args.force)
    data_dir = Path(cfg.run_dir) / "episodes"
    if args.checkpoint and Path(args.checkpoint).is_dir():
        data_dir = Path(args.checkpoint) / "episodes"
    dataset_file = eval_dataset(cfg, split, episodes, seed, data_dir)
    env = eval_env(cfg, split, episodes, seed, num_envs, data_dir)
    _check_checkpoint_fits(agent, cfg, env)
    t0 = time.perf_counter()
    s = evaluate(
        agent,
        env,
        episodes,
        device=device,
        seed=seed,
        greedy=args.greedy,
        progress=not args.no_progress,
        jsonl=out_json.with_suffix(".jsonl"),
    )
    from savn.config import env_value

    s.update(
        agent=name,
        privileged=bool(agent.privileged),
        checkpoint=args.checkpoint,
        checkpoint_file=None if ckpt is None else str(ckpt),
        split=split,
        seed=seed,
        greedy=bool(args.greedy),
        num_sources=env_value(cfg, "episode.num_sources"),
        sounds={"bank": cfg.sounds.bank, "split": cfg.sounds.split},
        seconds=time.perf_counter() - t0,
    )
    s.update(identity)
    s["episodes"] = int(s["episodes"])
    s["dataset_key"] = {k: v for k, v in key.items() if k != "hash"}
    # The evaluation set's file, relative to the summary (`savn viz trajectory|failures`).
    s["dataset_file"] = os.path.relpath(dataset_file.resolve(), out_json.parent.resolve())
    s["env"] = cfg.env
    if ckpt is not None:  # the frames the checkpoint was trained for (`savn table --paper`)
        from savn.rl.checkpoint import load_checkpoint

        s["train_frames"] = load_checkpoint(ckpt).get("frames")
    write_json(out_json, s)
    tag = " [privileged]" if agent.privileged else ""
    print(
        f"{name}{tag} on {s['episodes']} {split} episodes ({s['num_sources']} sources, "
        f"{cfg.sounds.bank}/{cfg.sounds.split}, {'greedy' if args.greedy else 'sampled'}): "
        f"SR {s['success']:.3f} ± {s['success_se']:.3f}  SPL {s['spl']:.3f} ± {s['spl_se']:.3f}"
        f"  SNA {s['sna']:.3f} ± {s['sna_se']:.3f}  -> {out_json}"
    )
    return 0


def cmd_pretrain(args) -> int:
    from savn.commands import device_arg
    from savn.pretrain import pretrain_extractor

    device = device_arg(args.device)
    cfg = config_from_args(args, setting_overrides(args.setting))
    out = Path(args.out) if args.out else Path(cfg.run_dir) / "extractor"
    res = pretrain_extractor(cfg, out, device, progress=not args.no_progress)
    print(json.dumps(res["summary"], indent=2))
    return 0


def cmd_viz_curves(args) -> int:
    from savn.viz.curves import plot_curves

    if args.labels and len(args.labels) != len(args.runs):
        from savn import ConfigError

        raise ConfigError(f"--labels: expected {len(args.runs)} labels, got {len(args.labels)}")
    plot_curves(args.runs, args.out, args.labels)
    print(f"wrote {args.out}")
    return 0


def _parse_procs(text: str) -> list[int]:
    from savn import ConfigError

    try:
        procs = [int(x) for x in text.split(",") if x.strip()]
    except ValueError:
        procs = []
    if not procs or min(procs) < 1:
        raise ConfigError(f"--procs {text!r}: expected positive process counts, e.g. 1,2")
    return procs


def cmd_bench_train(args) -> int:
    import os

    from savn.rl import distributed

    if args.procs is not None and "WORLD_SIZE" not in os.environ:
        return _bench_procs(args, _parse_procs(args.procs))
    try:
        return _bench_one(args)
    finally:
        distributed.shutdown()


def _bench_procs(args, procs: list[int]) -> int:
    """One torchrun run of `savn bench train` per process count; a table of them."""
    import subprocess
    import sys

    from savn import SavnError

    out = Path(args.out)
    runs = []
    for n in procs:
        part = out.with_name(f"{out.stem}-procs{n}.json")
        cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone"]
        cmd += [f"--nproc_per_node={n}", "-m", "savn", "bench", "train"]
        cmd += ["--agent", args.agent, "--updates", str(args.updates), "--envs", str(args.envs)]
        cmd += ["--device", args.device, "--out", str(part)]
        if args.config:
            cmd += ["--config", args.config]
        for o in args.overrides:
            cmd += ["--set", o]
        print(f"procs {n}: {' '.join(cmd)}", flush=True)
        r = subprocess.run(cmd)
        if r.returncode != 0:
            raise SavnError(f"bench train with {n} processes failed (exit status {r.returncode})")
        runs.append(json.loads(part.read_text()))
    base = runs[0]["frames_per_s"] / runs[0]["procs"]
    for r in runs:
        r["speedup_per_proc_vs_first"] = r["frames_per_s"] / r["procs"] / base
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({"runs": runs}, indent=2) + "\n")
    print(
        f"{'procs':>5} {'frames/s':>9} {'env s':>7} {'act s':>7} {'update s':>8} "
        f"{'allreduce s':>11}  threads env/torch"
    )
    for r in runs:
        print(
            f"{r['procs']:>5} {r['frames_per_s']:>9.0f} {r['env_s']:>7.2f} {r['act_s']:>7.2f} "
            f"{r['update_s']:>8.2f} {r['allreduce_s']:>11.3f}  "
            f"{r['env_threads']}/{r['torch_threads']}"
        )
    print(f"-> {out}")
    return 0


def _bench_one(args) -> int:
    import os
    import platform
    import tempfile

    from savn.train import Trainer

    cfg = config_from_args(
        args,
        [
            f"model.agent={args.agent}",
            f"train.num_envs={args.envs}",
            f"train.device={args.device}",
            "train.eval_every=0",
            "train.checkpoint_every=0",
        ],
    )
    with tempfile.TemporaryDirectory() as d:
        t = Trainer(cfg, Path(d) / "run", progress=False)
        for _ in range(args.warmup):  # first traces, allocations
            t.train_update()
        before = t.env._sim.cache_stats() or {}
        recs = [t.train_update() for _ in range(args.updates)]
        after = t.env._sim.cache_stats() or {}
    if not t.dist.is_main:
        return 0
    tot = sum(r["time/total_s"] for r in recs)  # the ranks' mean wall time per update
    frames = t.frames_per_update * len(recs)  # all ranks' frames
    res = {
        "agent": args.agent,
        "procs": t.dist.world_size,
        "envs": t.num_envs,
        "envs_total": t.num_envs * t.dist.world_size,
        "sensors": t.cfg.env["sensors"],
        "device": str(t.device),
        "env_threads": t.cfg.env["num_threads"],
        "torch_threads": t.threads,
        "updates": len(recs),
        "frames_per_s": frames / tot,
        "env_s": sum(r["time/env_s"] for r in recs),
        "act_s": sum(r["time/act_s"] for r in recs),
        "update_s": sum(r["time/update_s"] for r in recs),
        "allreduce_s": sum(r.get("time/allreduce_s", 0.0) for r in recs),
        "total_s": tot,
        "warmup_updates": args.warmup,
        # RIR-cache misses (source traces and per-pose RIR spectra computed) while measured
        "cache_misses": int(after.get("misses", 0)) - int(before.get("misses", 0)),
        "cache_hits": int(after.get("hits", 0)) - int(before.get("hits", 0)),
        # frames/s if the env took no time: what the learner alone allows
        "learner_frames_per_s": frames
        / max(sum(r["time/act_s"] + r["time/update_s"] for r in recs), 1e-9),
        "machine": f"{platform.machine()} {os.cpu_count()} cpus",
        "load_avg": os.getloadavg(),
    }
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(res, indent=2) + "\n")
    print(
        f"{args.agent}, {res['procs']} x {t.num_envs} envs, {res['device']}: "
        f"{res['frames_per_s']:.0f} frames/s end to end; env {res['env_s']:.1f} s, act "
        f"{res['act_s']:.1f} s, PPO update {res['update_s']:.1f} s (all-reduce "
        f"{res['allreduce_s']:.2f} s) of {tot:.1f} s (load avg {res['load_avg'][0]:.2f}); "
        f"learner alone {res['learner_frames_per_s']:.0f} frames/s; cache misses "
        f"{res['cache_misses']} / hits {res['cache_hits']} while measured"
    )
    return 0
