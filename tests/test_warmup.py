"""The supervised warm-up before PPO (`warmup` section, `Trainer.warmup`): random-walk rollouts,
then epochs on the privileged goal and Stop targets only. It must count its frames in the
budget, leave the three moves and the critic untouched (no action is imitated), lower the goal
loss it trains, resume after it without redoing it, and refuse configs it cannot run."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch
from conftest import tiny_train as tiny
from savn import ConfigError
from savn.config import load_config


def trainer(tmp_path, name="run", **sections):
    from savn.train import Trainer

    return Trainer(load_config(tiny(**sections)), tmp_path / name, progress=False)


WARM = {"frames": 48, "epochs": 3, "lr": 3e-3}
TRAIN = {"frames": 96}  # 2 envs x 8 steps = 16 frames a rollout: 3 warm-up rollouts, 3 PPO


def test_warmup_trains_perception_and_heads_not_the_moves_or_the_critic(tmp_path):
    t = trainer(tmp_path, model={"goal_coef": 0.5}, warmup=WARM, train=TRAIN)
    assert t.warmup_rollouts == 3 and t.total_updates == 3
    before = {k: v.clone() for k, v in t.agent.state_dict().items()}
    t.warmup()
    after = t.agent.state_dict()
    changed = {k for k in before if not torch.equal(before[k], after[k])}
    # The moves' rows of the actor and the critic get no gradient: bit-identical.
    assert torch.equal(before["actor.weight"][1:], after["actor.weight"][1:])
    assert torch.equal(before["actor.bias"][1:], after["actor.bias"][1:])
    assert "critic.weight" not in changed and "critic.bias" not in changed
    # The Stop head (the actor's first row), the goal head, the GRU and the audio CNN learn.
    assert not torch.equal(before["actor.weight"][0], after["actor.weight"][0])
    for k in ("goal_head.weight", "gru.weight_hh_l0", "audio.net.0.weight"):
        assert k in changed, k
    assert t.frames == 48 and t.warmed_up
    recs = [json.loads(x) for x in (tmp_path / "run" / "metrics.jsonl").read_text().splitlines()]
    warm = [r for r in recs if r.get("phase") == "warmup"]
    assert [r["epoch"] for r in warm] == [1, 2, 3]
    # Three passes over the same 48 frames at a high rate: the loss it trains goes down.
    assert warm[-1]["loss/goal_loss"] < warm[0]["loss/goal_loss"]


def test_warmup_frames_count_in_the_budget_and_resume_skips_it(tmp_path):
    from savn.train import Trainer

    t = trainer(tmp_path, model={"goal_coef": 0.5}, warmup=WARM, train=TRAIN)
    t.run(max_updates=1)
    assert t.update == 1 and t.frames == 48 + 16
    lines = (tmp_path / "run" / "metrics.jsonl").read_text().splitlines()
    r = Trainer(None, tmp_path / "run", resume=True, progress=False)
    assert r.warmed_up and r.frames == 64
    r.run()
    recs = [json.loads(x) for x in (tmp_path / "run" / "metrics.jsonl").read_text().splitlines()]
    assert recs[: len(lines)] == [json.loads(x) for x in lines]
    assert sum(r.get("phase") == "warmup" for r in recs) == 3  # not redone on resume
    assert [r["frames"] for r in recs if "phase" not in r] == [64, 80, 96]


@pytest.mark.parametrize(
    "sections, match",
    [
        ({"warmup": {"frames": 16}}, "model.goal_coef"),
        ({"warmup": {"frames": 96}, "model": {"goal_coef": 0.5}}, "leaves no PPO frames"),
        ({"warmup": {"stop_prob": 1.0}}, "warmup.stop_prob"),
        ({"warmup": {"lr": 0.0}}, "warmup.lr"),
        ({"warmup": {"epochs": 0}}, "warmup.epochs"),
    ],
)
def test_bad_warmup_config_is_named(sections, match):
    with pytest.raises(ConfigError, match=match):
        load_config(tiny(train=TRAIN, **sections))


REPO = Path(__file__).resolve().parents[1]
SHIPPED = sorted((REPO / "configs").glob("*.yaml"))


@pytest.mark.parametrize("path", SHIPPED, ids=lambda p: p.name)
@pytest.mark.parametrize("setting", ["2-heard", "3-unheard"])
def test_shipped_configs_load_with_every_setting(path, setting):
    from savn.commands.train import setting_overrides

    cfg = load_config(path, setting_overrides(setting))
    assert cfg.env["episode"]["num_sources"] == int(setting[0])
    assert cfg.sounds.split == setting.split("-")[1]


def test_table1_recipe_is_the_measured_one_and_trains_on_a_tiny_budget(tmp_path):
    """configs/table1.yaml: ESC-50, goal head, the warm-up and the 3x learning rate of
    RESULTS.md's best 240 k-frame run; shrunk to seconds (synthetic bank: CI's ESC-50 test
    lives in test_sounds.py), it warms up and trains."""
    from savn.train import Trainer

    cfg = load_config(REPO / "configs" / "table1.yaml")
    assert cfg.sounds.bank == "esc50" and cfg.model.goal_coef > 0
    assert cfg.warmup.frames == 48000 and cfg.ppo.lr == pytest.approx(7.5e-4)
    small = tiny(
        model={"agent": "avnav-label", "visual": [], "goal_coef": cfg.model.goal_coef},
        ppo={"entropy_coef": cfg.ppo.entropy_coef, "lr": cfg.ppo.lr},
        warmup={"frames": 16, "epochs": 1},
        train={"frames": 48},
    )
    t = Trainer(load_config(small), tmp_path / "t1", progress=False)
    t.run()
    assert t.warmed_up and t.frames == 48 and t.update == 2


def test_a_missing_esc50_bank_names_the_command_that_prepares_it(tmp_path):
    from conftest import run_savn

    r = run_savn(
        ["train", "--config", str(REPO / "configs" / "table1.yaml"), "--run-dir", "r"],
        cwd=tmp_path,
    )
    assert r.returncode != 0
    assert "savn data esc50" in r.stderr and "Traceback" not in r.stderr
    assert not (tmp_path / "r" / "metrics.jsonl").exists()
