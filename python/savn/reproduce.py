"""`savn reproduce`: the report's Table I end to end, resumable.

OUT/
  plan.json                        what was asked (frames, seeds, settings, agents, config)
  extractor/{heard,unheard}/       the U-Net pre-trained on the sound split (its data mixes 2
                                   and 3 sources, `extractor.num_sources`, so one serves both
                                   source counts); done when extractor.pt + summary.json exist
  runs/{setting}/{agent}/seed{k}/  one `savn train` run directory; done.json once its frame
                                   budget is spent (a run without it is resumed from
                                   ckpt/latest.pt, or restarted if it never checkpointed)
  episodes/                        the evaluation sets (eval.split), one per setting, shared
  eval/{setting}/{agent}-seed{k}.json (+ .jsonl)  summaries and per-episode rows (actions,
                                   start room); done when the JSON exists and was measured on
                                   the run's final frame count
  table.md, table.csv, breakdown.md

Learned agents are evaluated on their last checkpoint (the budget's end) unless training
validated (`train.eval_every` > 0), then on ckpt/best.pt. Baselines are evaluated once per
seed with that seed as their RNG seed, on the same episodes (the config's eval.split).
"""

from __future__ import annotations

import json
import shutil
import time
from pathlib import Path

from savn import ConfigError
from savn.config import load_config
from savn.fileio import write_text_atomic

DEFAULT_AGENTS = (
    "random-perfect-stop",
    "forward-perfect-stop",
    "avnav-label",
    "disentangler",
    "extractor",
    "disentangler-audio",
    "oracle-audio",
)


def _read_json(p: Path) -> dict | None:
    try:
        return json.loads(p.read_text())
    except (FileNotFoundError, json.JSONDecodeError):
        return None


class Reproduction:
    def __init__(
        self,
        out,
        frames: int,
        seeds: int,
        settings=None,
        agents=None,
        config=None,
        overrides=(),
        episodes: int | None = None,
        device: str = "auto",
        progress: bool = True,
    ):
        from savn.commands.train import SETTINGS
        from savn.models import AGENTS, LEARNED

        self.out = Path(out)
        self.frames = int(frames)
        self.seeds = int(seeds)
        if self.frames < 1:
            raise ConfigError(f"--frames: expected a positive number, got {frames}")
        if self.seeds < 1:
            raise ConfigError(f"--seeds: expected a positive number, got {seeds}")
        self.settings = list(settings or SETTINGS)
        for s in self.settings:
            if s not in SETTINGS:
                raise ConfigError(f"--settings {s!r}: expected some of {', '.join(SETTINGS)}")
        self.agents = list(agents or DEFAULT_AGENTS)
        for a in self.agents:
            if a not in AGENTS:
                raise ConfigError(f"--agents {a!r}: expected some of {', '.join(AGENTS)}")
        self.learned = [a for a in self.agents if a in LEARNED]
        self.config = config
        self.overrides = list(overrides)
        self.base = load_config(config, self.overrides)  # fail early on a bad file / --set
        self.episodes = int(episodes) if episodes is not None else self.base.eval.episodes
        if self.episodes < 1:
            raise ConfigError(f"--episodes: expected a positive number, got {episodes}")
        self.device = device
        self.progress = progress
        self.log: list[str] = []  # what each job did: "ran" or "skipped"

    # ---------- configs ----------
    def config_hash(self) -> str:
        import hashlib

        text = json.dumps(self.base.to_dict(), sort_keys=True)
        return hashlib.sha256(text.encode()).hexdigest()

    def setting_config(self, setting: str, extra=()):
        from savn.commands.train import setting_overrides

        return load_config(self.config, [*setting_overrides(setting), *extra, *self.overrides])

    def extractor_dir(self, setting: str) -> Path:
        from savn.commands.train import SETTINGS

        return self.out / "extractor" / SETTINGS[setting][1]

    def run_dir(self, setting: str, agent: str, seed: int) -> Path:
        return self.out / "runs" / setting / agent / f"seed{seed}"

    def eval_json(self, setting: str, agent: str, seed: int) -> Path:
        return self.out / "eval" / setting / f"{agent}-seed{seed}.json"

    # ---------- the plan ----------
    def jobs(self) -> list[tuple]:
        jobs: list[tuple] = []
        if "extractor" in self.learned:
            seen = set()
            for s in self.settings:
                d = self.extractor_dir(s)
                if d not in seen:
                    seen.add(d)
                    jobs.append(("pretrain", s, None, None))
        for s in self.settings:
            for a in self.learned:
                for k in range(self.seeds):
                    jobs.append(("train", s, a, k))
        for s in self.settings:
            for a in self.agents:
                for k in range(self.seeds):
                    jobs.append(("eval", s, a, k))
        return jobs

    def run(self) -> dict:
        from savn.fileio import write_json

        self.out.mkdir(parents=True, exist_ok=True)
        plan = {
            "frames": self.frames,
            "seeds": self.seeds,
            "settings": self.settings,
            "agents": self.agents,
            "config": None if self.config is None else str(self.config),
            "overrides": self.overrides,
            "episodes": self.episodes,
            "resolved_config_sha256": self.config_hash(),
        }
        old = _read_json(self.out / "plan.json")
        if old is not None:
            # Frames, seeds, settings and agents may grow; what every run shares may not change.
            for k in ("resolved_config_sha256", "episodes"):
                if old.get(k) != plan[k]:
                    raise ConfigError(
                        f"{self.out / 'plan.json'}: `{k}` was {old.get(k)!r}, now {plan[k]!r}: "
                        "this folder holds runs of another configuration; use another --out"
                    )
        write_json(self.out / "plan.json", plan)
        jobs = self.jobs()
        t0 = time.perf_counter()
        for i, job in enumerate(jobs, 1):
            kind, s, a, k = job
            what = f"{kind} {s}" + (f" {a} seed {k}" if a else "")
            t1 = time.perf_counter()
            did = getattr(self, f"_{kind}")(s, a, k)
            self.log.append(f"{'ran' if did else 'skipped'} {what}")
            el = time.perf_counter() - t0
            print(
                f"[{i}/{len(jobs)}] {what}: "
                f"{f'done in {time.perf_counter() - t1:.0f} s' if did else 'already done'}"
                f" (elapsed {el:.0f} s)",
                flush=True,
            )
        return self.write_table()

    # ---------- jobs; each returns True when it did work ----------
    def _pretrain(self, setting, _a, _k) -> bool:
        from savn.pretrain import pretrain_extractor
        from savn.train import resolve_device

        d = self.extractor_dir(setting)
        if (d / "extractor.pt").is_file() and (d / "summary.json").is_file():
            return False
        cfg = self.setting_config(setting)
        pretrain_extractor(cfg, d, resolve_device(self.device), progress=self.progress)
        return True

    def _train(self, setting, agent, seed) -> bool:
        from savn.fileio import write_json
        from savn.train import Trainer

        rd = self.run_dir(setting, agent, seed)
        done = _read_json(rd / "done.json")
        if done is not None and done.get("budget", 0) >= self.frames:
            return False
        if (rd / "ckpt" / "latest.pt").is_file():
            t = Trainer(None, rd, resume=True, progress=self.progress, frames=self.frames)
        else:
            if rd.exists():
                print(f"savn: {rd}: an unfinished run with no checkpoint; starting it again")
                shutil.rmtree(rd)
            extra = [
                f"model.agent={agent}",
                f"train.seed={seed}",
                f"train.frames={self.frames}",
                f"train.device={self.device}",
            ]
            if agent == "extractor":
                ext = (self.extractor_dir(setting) / "extractor.pt").resolve()
                extra.append(f"model.extractor_checkpoint={ext}")
            t = Trainer(self.setting_config(setting, extra), rd, progress=self.progress)
        t.run()
        if t.stopped_by:  # preempted (SIGTERM / SIGUSR1): stop here, the next call resumes
            print(f"savn: {rd}: stopped by {t.stopped_by}; run `savn reproduce` again to resume")
            raise SystemExit(0)
        if t.update >= t.total_updates:
            write_json(rd / "done.json", {"budget": self.frames, "frames": t.frames})
        else:
            print(f"savn: {rd}: stopped at {t.frames} of {self.frames} frames; run again to finish")
        return True

    def _eval(self, setting, agent, seed) -> bool:
        from savn.commands.train import SETTINGS
        from savn.fileio import write_json
        from savn.models import BASELINES
        from savn.train import agent_from_checkpoint, resolve_device
        from savn.trajectories import evaluate_recorded

        path = self.eval_json(setting, agent, seed)
        old = _read_json(path)
        device = resolve_device(self.device)
        train_frames = None
        if agent in BASELINES:
            cfg = self.setting_config(setting, ["env.sensors=[pose]"])
            ag = BASELINES[agent](seed)
            ckpt = None
        else:
            rd = self.run_dir(setting, agent, seed)
            done = _read_json(rd / "done.json")
            if done is None:
                print(f"savn: {rd}: not trained to its budget; evaluation skipped")
                return False
            train_frames = done["frames"]
            ckpt = rd / "ckpt" / ("best.pt" if (rd / "ckpt" / "best.pt").is_file() else "latest.pt")
            ag, cfg = agent_from_checkpoint(ckpt, device)
        from savn.table import valid_summary

        if valid_summary(old) and old.get("train_frames") == train_frames:
            return False
        split = cfg.eval.split
        t0 = time.perf_counter()
        s = evaluate_recorded(
            ag,
            cfg,
            split,
            self.episodes,
            cfg.eval.seed,
            cfg.eval.num_envs,
            self.out / "episodes",
            path.with_suffix(".jsonl"),
            device=device,
            greedy=cfg.eval.greedy,
            progress=self.progress,
        )
        n, sounds = SETTINGS[setting]
        s.update(
            agent=agent,
            privileged=bool(ag.privileged),
            checkpoint=None if ckpt is None else str(ckpt),
            setting=setting,
            train_seed=seed,
            train_frames=train_frames,
            split=split,
            seed=cfg.eval.seed,
            greedy=bool(cfg.eval.greedy),
            num_sources=n,
            sounds={"bank": cfg.sounds.bank, "split": sounds},
            seconds=time.perf_counter() - t0,
        )
        write_json(path, s)
        return True

    # ---------- the table ----------
    def write_table(self) -> dict:
        from savn import table

        sums = [
            table.read_summary(p)
            for s in self.settings
            for a in self.agents
            for k in range(self.seeds)
            if (p := self.eval_json(s, a, k)).is_file()
        ]
        if not sums:
            raise table.TableError(f"{self.out}: no evaluation finished; nothing to tabulate")
        agg = table.aggregate(sums)
        md = table.markdown(agg, paper=True)
        write_text_atomic(self.out / "table.md", md)
        write_text_atomic(self.out / "table.csv", table.csv_text(agg, paper=True))
        bd = table.breakdown_markdown(table.breakdown(sums))
        write_text_atomic(self.out / "breakdown.md", bd)
        return {"table": md, "breakdown": bd, "summaries": len(sums), "log": self.log}
