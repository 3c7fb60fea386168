"""Agents and training (#8): every agent trains, checkpoints reload to the same actions, a
resumed run continues bit for bit, the disentangler's regulariser and the autoreset masking do
what they claim, evaluation plays each episode once, bad input is named."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from conftest import TINY_TRAIN as TINY
from conftest import tiny_train as tiny
from savn import ConfigError
from savn.config import load_config
from savn.models import LEARNED, build_agent
from savn.models.policy import absent_mask, block_penalty, stop_bce, target_block
from savn.models.unet import UNetExtractor, load_extractor, save_extractor
from savn.rl.checkpoint import CheckpointError, load_checkpoint, save_atomic
from savn.rl.ppo import PPO
from savn.rl.storage import RolloutStorage


@pytest.fixture(scope="module")
def extractor_ckpt(tmp_path_factory):
    p = tmp_path_factory.mktemp("ext") / "extractor.pt"
    torch.manual_seed(0)
    save_extractor(p, UNetExtractor(10, base=8), {"val_mse": 0.0})
    return p


def trainer(tmp_path, name="run", **sections):
    from savn.train import Trainer

    return Trainer(load_config(tiny(**sections)), tmp_path / name, progress=False)


@pytest.mark.parametrize("agent", sorted(LEARNED))
def test_each_agent_trains_two_updates_with_finite_losses(tmp_path, agent, extractor_ckpt):
    model = {"agent": agent, "extractor_checkpoint": str(extractor_ckpt)}
    if agent == "avnav-label":
        model["visual"] = ["rgb"]
        t = trainer(tmp_path, model=model, env={**TINY["env"], "sensors": ["rgb", "audio"]})
    else:
        t = trainer(tmp_path, model=model)
    before = {k: v.clone() for k, v in t.agent.state_dict().items()}
    recs = [t.train_update() for _ in range(2)]
    for r in recs:
        losses = {k: v for k, v in r.items() if k.startswith("loss/")}
        assert losses and all(np.isfinite(v) for v in losses.values()), losses
    after = t.agent.state_dict()
    changed = [k for k in before if not torch.equal(before[k], after[k])]
    assert any(k.startswith("actor") for k in changed)
    if agent == "extractor":  # frozen U-Net
        assert not any(k.startswith("extractor.") for k in changed)
    if agent.startswith("disentangler"):
        assert all("loss/disentangle" in r for r in recs)


def test_extractor_estimate_is_stored_once_per_step(tmp_path, extractor_ckpt):
    """The frozen U-Net runs at rollout time only: storage keeps its estimate, which is the
    U-Net's mask for the stored class times the stored mixture (not the mixture itself), and
    the PPO epochs read it instead of recomputing."""
    t = trainer(tmp_path, model={"agent": "extractor", "extractor_checkpoint": str(extractor_ckpt)})
    t.collect()
    obs = t.storage.obs
    mix = obs["audio"].flatten(0, 1)
    with torch.no_grad():
        mask = t.agent.extractor.mask(mix, obs["target_class"].flatten())
    est = obs["audio_est"].flatten(0, 1)
    np.testing.assert_allclose(est.numpy(), mask.numpy() * mix.numpy(), rtol=1e-5, atol=1e-6)
    assert float((est - mix).abs().mean()) > 0.05 * float(mix.abs().mean())

    def unreachable(*args):
        raise AssertionError("the PPO update ran the frozen U-Net")

    t.agent.extractor.mask = unreachable
    stats = t.ppo.update(t.storage, 0, torch.Generator().manual_seed(0))
    assert all(np.isfinite(v) for v in stats.values())


def _actions(agent, obs, info, steps=1):
    from savn.evaluate import AgentRunner

    r = AgentRunner(agent, len(info["is_first"]), "cpu", seed=3)
    return [r.act(obs, info) for _ in range(steps)]


def test_checkpoint_reloads_to_identical_actions(tmp_path):
    from savn.train import agent_from_checkpoint

    t = trainer(tmp_path, model={"agent": "disentangler"})
    t.train_update()
    t.save()
    agent, cfg = agent_from_checkpoint(tmp_path / "run" / "ckpt" / "latest.pt")
    assert cfg.model.agent == "disentangler"
    obs, info = t.env.reset(seed=5)
    a1 = _actions(t.agent, obs, info, 3)
    a2 = _actions(agent, obs, info, 3)
    assert all(np.array_equal(x, y) for x, y in zip(a1, a2, strict=True))
    t.agent.eval()
    with torch.no_grad():
        from savn.evaluate import obs_to_torch

        x = obs_to_torch(obs, info, t.agent.obs_keys(), torch.device("cpu"))
        first = torch.ones(1, 2, dtype=torch.bool)
        h = t.agent.initial_state(2, "cpu")
        assert torch.equal(t.agent(x, h, first).logits, agent(x, h, first).logits)


def test_resume_after_update_two_matches_an_uninterrupted_run(tmp_path):
    from savn.train import Trainer

    full = trainer(tmp_path, "full")
    ref = [full.train_update() for _ in range(3)]
    part = trainer(tmp_path, "part")
    part.train_update()
    part.train_update()
    part.save()
    del part
    resumed = Trainer(load_config(None), tmp_path / "part", resume=True, progress=False)
    assert resumed.update == 2
    r3 = resumed.train_update()
    for k, v in ref[2].items():
        if k.startswith(("loss/", "train/")):
            assert r3[k] == v, (k, r3[k], v)


def test_initial_weights_do_not_depend_on_torch_threads(tmp_path):
    """A seed gives the same initial weights whatever torch's thread count was when the trainer
    was built (orthogonal init's QR rounds differently on two threads than on one)."""
    threads = torch.get_num_threads()
    try:
        torch.set_num_threads(2)
        a = trainer(tmp_path, "a").agent.state_dict()
        torch.set_num_threads(1)
        b = trainer(tmp_path, "b").agent.state_dict()
    finally:
        torch.set_num_threads(threads)
    assert a.keys() == b.keys()
    for k in a:
        assert torch.equal(a[k], b[k]), k


def test_new_run_refuses_a_used_run_directory(tmp_path):
    t = trainer(tmp_path)
    t.train_update()
    t.save()
    before = (tmp_path / "run" / "config.yaml").read_text()
    with pytest.raises(ConfigError, match="holds a run already"):
        trainer(tmp_path)
    assert (tmp_path / "run" / "config.yaml").read_text() == before


def test_corrupt_checkpoint_is_named_and_the_previous_one_used(tmp_path):
    from savn.train import Trainer

    t = trainer(tmp_path)
    t.train_update()
    t.save()
    t.train_update()
    t.save()  # latest = update 2, previous = update 1
    latest = tmp_path / "run" / "ckpt" / "latest.pt"
    raw = latest.read_bytes()
    latest.write_bytes(raw[: len(raw) // 2])  # truncated
    with pytest.raises(CheckpointError, match="latest.pt.*truncated or corrupt"):
        load_checkpoint(latest)
    r = Trainer(load_config(None), tmp_path / "run", resume=True, progress=False)
    assert r.update == 1
    (tmp_path / "run" / "ckpt" / "previous.pt").write_bytes(b"garbage")
    with pytest.raises(CheckpointError, match="no good checkpoint"):
        Trainer(load_config(None), tmp_path / "run", resume=True, progress=False)


def test_disentangler_regulariser_zero_on_present_blocks_positive_on_absent():
    block, classes = 4, 10
    present = torch.zeros(3, classes)
    present[0, [1, 7]] = 1
    present[1, [0, 2, 9]] = 1
    present[2, :] = 1
    b = absent_mask(present, block)
    assert b.shape == (3, classes * block)
    h = torch.zeros(3, classes * block)
    for i in range(3):  # features only on present blocks -> no penalty
        h[i] = present[i].repeat_interleave(block) * torch.randn(classes * block)
    assert torch.all(block_penalty(h, present, block) == 0)
    h2 = h.clone()
    h2[0, 3 * block] = 0.5  # class 3 is absent from sample 0
    pen = block_penalty(h2, present, block)
    assert pen[0] == pytest.approx(0.25) and pen[1] == 0 and pen[2] == 0
    # only the target block reaches the heads
    feats = torch.arange(2 * classes * block, dtype=torch.float32).view(2, -1)
    tb = target_block(feats, torch.tensor([7, 0]), block)
    assert torch.equal(tb[0], feats[0, 28:32]) and torch.equal(tb[1], feats[1, 0:4])


def test_disentangler_loss_term_through_the_agent(tmp_path):
    cfg = load_config(tiny(model={"agent": "disentangler", "alpha": 0.5}))
    shapes = {"audio": (2, 65, 26)}
    agent = build_agent("disentangler", cfg.model, shapes, 10)
    assert agent.hidden_size == 640 and agent.actor.in_features == 64
    obs = {
        "audio": torch.rand(6, 2, 65, 26),
        "target_class": torch.tensor([1, 2, 1, 2, 1, 2]),
        "classes_present": torch.zeros(6, 10),
    }
    obs["classes_present"][:, [1, 2]] = 1
    out = agent(obs, agent.initial_state(2, "cpu"), torch.zeros(3, 2, dtype=torch.bool))
    valid = torch.ones(6, dtype=torch.bool)
    term = agent.aux_losses(out, obs, valid)["disentangle"]
    gru = out.extras["gru"].view(6, 10, 64)
    manual = 0.5 * gru[:, [0, 3, 4, 5, 6, 7, 8, 9]].pow(2).sum(dim=(1, 2)).mean()
    assert float(term.detach()) == pytest.approx(float(manual.detach()), rel=1e-5)
    assert float(term.detach()) > 0
    # invalid steps are excluded from the mean
    valid[:3] = False
    term2 = agent.aux_losses(out, obs, valid)["disentangle"]
    manual2 = 0.5 * gru[3:, [0, 3, 4, 5, 6, 7, 8, 9]].pow(2).sum(dim=(1, 2)).mean()
    assert float(term2.detach()) == pytest.approx(float(manual2.detach()), rel=1e-5)


def _random_storage(agent, t_len=6, n=2, seed=0):
    g = torch.Generator().manual_seed(seed)
    st = RolloutStorage(
        t_len,
        n,
        {
            "audio": ((2, 65, 26), torch.float32),
            "target_class": ((), torch.long),
            "classes_present": ((10,), torch.float32),
        },
        agent.hidden_size,
        "cpu",
    )
    st.obs["audio"].copy_(torch.rand(st.obs["audio"].shape, generator=g))
    st.obs["target_class"].fill_(3)
    st.obs["classes_present"][..., [3, 5]] = 1
    st.actions.copy_(torch.randint(0, 4, (t_len, n), generator=g))
    st.rewards.copy_(torch.randn(t_len, n, generator=g))
    st.values.copy_(torch.randn(t_len, n, generator=g))
    st.logprobs.copy_(-torch.rand(t_len, n, generator=g))
    st.valid.fill_(True)
    # env 0: the episode ends (Stop) at t=2; t=3 is the reset transition; t=4 a new episode.
    st.terminated[2, 0] = True
    st.valid[3, 0] = False
    st.first[0, :] = True
    st.first[4, 0] = True
    return st


def test_reset_step_transitions_contribute_nothing():
    cfg = load_config(tiny())
    agent = build_agent("avnav-label", cfg.model, {"audio": (2, 65, 26)}, 10)
    ppo = PPO(agent, cfg.ppo, 10)

    def loss_of(st):
        st.compute_returns(torch.zeros(2), 0.99, 0.95)
        mb = next(st.minibatches(1, torch.Generator().manual_seed(0)))
        agent.zero_grad()
        loss, terms = ppo.losses(mb, 0.1)
        loss.backward()
        grads = torch.cat([p.grad.flatten() for p in agent.parameters() if p.grad is not None])
        return float(loss.detach()), terms, grads, st.advantages.clone()

    a = _random_storage(agent)
    base = loss_of(a)
    b = _random_storage(agent)
    # Change everything the env reports on the ignored transition: its action, reward,
    # log-probability, termination flags and on_target label.
    b.actions[3, 0] = (b.actions[3, 0] + 1) % 4
    b.rewards[3, 0] = 1000.0
    b.logprobs[3, 0] = -9.0
    b.truncated[3, 0] = True
    b.on_target[3, 0] = True
    other = loss_of(b)
    assert other[0] == pytest.approx(base[0], abs=1e-6)
    assert torch.allclose(other[2], base[2], atol=1e-6)
    assert torch.equal(other[3], base[3])
    assert base[3][3, 0] == 0.0
    # GAE stops at the Stop: advantage at t=2 is r - V (no bootstrap from the next episode).
    assert float(base[3][2, 0]) == pytest.approx(float(a.rewards[2, 0] - a.values[2, 0]))


def test_stop_bce_prefers_stop_on_target():
    logits = torch.tensor([[5.0, 0.0, 0.0, 0.0], [-5.0, 0.0, 0.0, 0.0]])
    on = torch.tensor([True, True])
    p_stop = torch.softmax(logits, dim=-1)[:, 0]
    assert torch.allclose(stop_bce(logits, on), -torch.log(p_stop), atol=1e-5)
    assert torch.allclose(stop_bce(logits, ~on), -torch.log1p(-p_stop), atol=1e-5)
    assert stop_bce(logits, on)[0] < stop_bce(logits, on)[1]


def test_unet_shapes_and_mask_range():
    m = UNetExtractor(10, base=8, mask_max=3.0)
    x = torch.rand(4, 2, 65, 26)
    mask = m.mask(x, torch.tensor([0, 3, 5, 9]))
    mask = mask.detach()
    assert mask.shape == x.shape and float(mask.min()) >= 0 and float(mask.max()) <= 3.0
    assert m.estimate(x, torch.zeros(4, dtype=torch.long)).shape == x.shape


def test_extractor_checkpoint_errors(tmp_path):
    p = tmp_path / "e.pt"
    save_extractor(p, UNetExtractor(7, base=8), {})
    with pytest.raises(ConfigError, match="trained for 7 classes.*has 10"):
        load_extractor(p, 10)
    q = tmp_path / "policy.pt"
    save_atomic(q, {"kind": "savn-policy"})
    with pytest.raises(ConfigError, match="not an extractor"):
        load_extractor(q, 10)
    cfg = load_config(tiny(model={"agent": "extractor"}))
    with pytest.raises(ConfigError, match="model.extractor_checkpoint"):
        build_agent("extractor", cfg.model, {"audio": (2, 65, 26)}, 10)


@pytest.mark.parametrize(
    "override, match",
    [
        ("model.agent=nope", "unknown agent 'nope'"),
        ("ppo.gamma=1.5", "ppo.gamma"),
        ("train.num_envs=0", "train.num_envs"),
        ("ppo.lr=-1", "ppo.lr"),
        ("train.frames=abc", "train.frames.*integer"),
        ("model.visual=[sonar]", r"model.visual\[0\]"),
        ("ppo.bogus=1", "ppo.bogus.*unknown key"),
    ],
)
def test_bad_training_config_is_named(override, match):
    from savn.train import prepare_config

    with pytest.raises(ConfigError, match=match):
        prepare_config(load_config(tiny(), [override]))


def test_eval_plays_each_episode_once_and_baselines(tmp_path):
    from savn.evaluate import eval_env, evaluate
    from savn.models import BASELINES

    cfg = load_config(tiny())
    env = eval_env(cfg, "val", 7, 0, 3, tmp_path)  # 3 envs do not divide 7 episodes
    s = evaluate(
        BASELINES["random-perfect-stop"](0), env, 7, progress=False, jsonl=tmp_path / "e.jsonl"
    )
    rows = [json.loads(x) for x in (tmp_path / "e.jsonl").read_text().splitlines()]
    ids = [r["episode_id"] for r in rows]
    assert s["episodes"] == 7 and len(set(ids)) == 7
    from savn import _sim

    ds = json.loads(_sim.load_dataset_json(str(next(tmp_path.glob("val-7x2*.json.gz")))))
    assert sorted(ids) == sorted(e["episode_id"] for e in ds["episodes"])
    # perfect stopping: every stop is a success, so SR = stopped share
    assert all(r["success"] == float(r["stopped"]) for r in rows)
    assert 0 <= s["spl"] <= s["success"] <= 1
    # deterministic for a seed
    env2 = eval_env(cfg, "val", 7, 0, 3, tmp_path)
    s2 = evaluate(BASELINES["random-perfect-stop"](0), env2, 7, progress=False)
    assert s2 == s


def test_eval_plays_each_episode_once_with_a_learned_recurrent_agent(tmp_path):
    """A recurrent agent evaluated on 3 envs (which do not divide 7 episodes) plays each
    episode once, and greedily each episode's result is that of the episode played alone on
    one env: the GRU state is reset at every episode start and no env's state leaks into
    another's. The actor's weights are scaled up so the greedy choice is decisive (no
    near-ties for rounding to flip between batch sizes)."""
    from savn.evaluate import eval_env, evaluate

    cfg = load_config(tiny(env={**TINY["env"], "max_steps": 12}))
    torch.manual_seed(1)
    agent = build_agent("avnav-label", cfg.model, {"audio": (2, 65, 26)}, 10)
    with torch.no_grad():
        agent.actor.weight.mul_(300.0)
    env = eval_env(cfg, "val", 7, 0, 3, tmp_path)
    s = evaluate(agent, env, 7, greedy=True, progress=False, jsonl=tmp_path / "e.jsonl")
    rows = [json.loads(x) for x in (tmp_path / "e.jsonl").read_text().splitlines()]
    ids = [r["episode_id"] for r in rows]
    assert s["episodes"] == 7 and len(set(ids)) == 7
    from savn import _sim

    ds = json.loads(_sim.load_dataset_json(str(next(tmp_path.glob("val-7x2*.json.gz")))))
    assert sorted(ids) == sorted(e["episode_id"] for e in ds["episodes"])
    alone = eval_env(cfg, "val", 7, 0, 1, tmp_path)
    evaluate(agent, alone, 7, greedy=True, progress=False, jsonl=tmp_path / "one.jsonl")
    rows1 = [json.loads(x) for x in (tmp_path / "one.jsonl").read_text().splitlines()]
    assert rows1 == rows
    # Not a trivial agent: it neither stops at once nor always times out the same way.
    assert len({r["num_actions"] for r in rows}) > 1


def test_supervised_stop_head_is_moved_only_by_the_stop_loss():
    cfg = load_config(tiny(ppo={"stop_coef": 1.0}))
    agent = build_agent("avnav-label", cfg.model, {"audio": (2, 65, 26)}, 10)
    st = _random_storage(agent)
    st.compute_returns(torch.zeros(2), 0.99, 0.95)
    mb = next(st.minibatches(1, torch.Generator().manual_seed(0)))
    out = agent(mb["obs"], mb["h0"], mb["first"])
    assert torch.allclose(out.logits.exp().sum(-1), torch.ones(len(out.logits)), atol=1e-5)
    assert float(out.logits.exp()[:, 0].mean().detach()) == pytest.approx(0.25, abs=0.02)
    cfg.ppo.stop_coef = 1e-12  # PPO terms alone (the stop loss scaled away)
    ppo = PPO(agent, cfg.ppo, 10)
    loss, _ = ppo.losses(mb, 0.1)
    agent.zero_grad()
    loss.backward()
    g = agent.actor.weight.grad
    assert float(g[0].abs().max()) < 1e-9 < float(g[1:].abs().max())


def test_env_state_round_trip_replays_exactly():
    import savn

    cfg = load_config(tiny())
    env = savn.make_vector_env(cfg, num_envs=3)
    env.reset(seed=4)
    rng = np.random.default_rng(0)
    for _ in range(5):
        env.step(rng.integers(0, 4, 3))
    state = env.get_state()
    actions = [rng.integers(0, 4, 3) for _ in range(12)]

    def play():
        out = []
        for a in actions:
            obs, r, term, trunc, info = env.step(a)
            out.append((obs["audio"].copy(), r.copy(), term.copy(), info["episode_id"].copy()))
        return out

    first = play()
    env.set_state(state)
    second = play()
    for x, y in zip(first, second, strict=True):
        for u, v in zip(x, y, strict=True):
            assert np.array_equal(u, v)
    other = savn.make_vector_env(cfg, num_envs=2)
    with pytest.raises(ValueError, match="snapshot of 3 envs, this batch has 2"):
        other.set_state(state)
    with pytest.raises(ValueError, match="state"):
        env.set_state("{not json")


def test_update_replays_the_rollout_log_probs_and_values(tmp_path):
    """Before any gradient step, the recurrent minibatch forward (whole sequences, state reset
    at episode starts) reproduces the log-probabilities and values of the rollout: ratio 1."""
    t = trainer(tmp_path, ppo={"rollout_steps": 12, "num_minibatches": 1})
    t.collect()
    st = t.storage
    assert st.first[1:].any(), "the rollout should contain an episode start"
    mb = next(st.minibatches(1, torch.Generator().manual_seed(0)))
    with torch.no_grad():
        out = t.agent(mb["obs"], mb["h0"], mb["first"])
    logp = torch.log_softmax(out.logits, -1).gather(1, mb["actions"][:, None]).squeeze(1)
    assert torch.allclose(logp, mb["logprobs"], atol=1e-5)
    assert torch.allclose(out.value, mb["values"], atol=1e-5)


def test_agent_names_match_the_registry():
    from savn.agent_names import BASELINE_NAMES, LEARNED_NAMES
    from savn.models import BASELINES

    assert tuple(LEARNED) == LEARNED_NAMES and tuple(BASELINES) == BASELINE_NAMES


def test_goal_vector_geometry():
    from savn.models.policy import goal_vector

    # heading 0 faces +y, turning left adds pi/2 (DESIGN.md): a target 2 m ahead, one 1 m to the
    # left, one behind an agent facing -x, and one on the agent.
    pose = torch.tensor(
        [[1.0, 1.0, 0.0, 0.0], [1.0, 1.0, 0.0, 0.0], [0.0, 0.0, np.pi / 2, 0.0], [3.0, 4.0, 1.0, 0]]
    )
    target = torch.tensor([[1.0, 3.0], [0.0, 1.0], [1.0, 0.0], [3.0, 4.0]])
    g = goal_vector(pose, target)
    want = torch.tensor(
        [[1.0, 0.0, np.log(3.0)], [0.0, 1.0, np.log(2.0)], [-1.0, 0.0, np.log(2.0)], [1, 0, 0]],
        dtype=torch.float32,
    )
    assert torch.allclose(g, want, atol=1e-5)


def test_goal_head_trains_on_privileged_targets_and_eval_does_not_read_them(tmp_path):
    t = trainer(tmp_path, model={"goal_coef": 0.5})
    assert "pose" in t.cfg.env["sensors"]
    assert "goal" in t.agent.train_keys() and "goal" not in t.agent.obs_keys()
    # Record, at every env step of the second update's rollout, each env's pose and its
    # episode's target source: the stored targets are recomputed from them below.
    seen, step = [], t.env.step

    def recording_step(actions):
        eps = [t.env.episode(i) for i in range(t.num_envs)]
        target = [e["sources"][e["target"]]["position"][:2] for e in eps]
        seen.append((np.array(t.obs["pose"], dtype=np.float64), np.array(target)))
        return step(actions)

    recs = [t.train_update()]
    t.env.step = recording_step
    recs.append(t.train_update())
    assert all(np.isfinite(r["loss/goal_loss"]) and r["loss/goal_loss"] > 0 for r in recs)
    # The stored targets are the geometry of each env's episode at each valid step: the
    # bearing of the target from the agent's facing direction (heading 0 faces +y, so the
    # facing angle is heading + pi/2 from +x; left positive) and log(1 + straight-line
    # distance), by numpy from the recorded pose and target.
    assert len(seen) == t.storage.steps
    goal = t.storage.obs["goal"].numpy()
    valid = t.storage.valid.numpy()
    for k, (pose, target) in enumerate(seen):
        d = target - pose[:, :2]
        rel = np.arctan2(d[:, 1], d[:, 0]) - (pose[:, 2] + np.pi / 2)
        want = np.stack([np.cos(rel), np.sin(rel), np.log1p(np.hypot(d[:, 0], d[:, 1]))], 1)
        np.testing.assert_allclose(goal[k][valid[k]], want[valid[k]], atol=1e-5)
    assert valid.sum() > 0 and np.ptp(goal[valid][:, 2]) > 0.1  # not one constant target
    without = trainer(tmp_path, name="plain")
    assert without.agent.goal_head is None and "goal" not in without.agent.train_keys()


@pytest.mark.parametrize("episode_len", [1, 3, 7, 40])
def test_masked_gru_matches_nn_gru_cut_at_episode_starts(episode_len):
    """Same outputs, last state and gradients (inputs, initial state, every parameter) as
    nn.GRU restarted per segment, in float64 (tolerance: rounding of 40-step recurrences)."""
    from savn.models.gru import masked_gru, segment_gru

    torch.manual_seed(episode_len)
    t_len, n, f, hid = 40, 3, 6, 5
    gru = torch.nn.GRU(f, hid).double()
    first = torch.zeros(t_len, n, dtype=torch.bool)
    for i in range(n):  # each env its own phase; env 0 also starts at t = 0
        first[i % episode_len :: episode_len, i] = True
    x = torch.randn(t_len, n, f, dtype=torch.float64, requires_grad=True)
    h0 = torch.randn(n, hid, dtype=torch.float64, requires_grad=True)
    w_out = torch.randn(t_len, n, hid, dtype=torch.float64)
    w_last = torch.randn(n, hid, dtype=torch.float64)
    results = []
    for fn in (segment_gru, masked_gru):
        out, h = fn(gru, x, h0, first)
        gru.zero_grad()
        x.grad = h0.grad = None
        ((out * w_out).sum() + (h * w_last).sum()).backward()
        grads = [x.grad.clone(), h0.grad.clone(), *(p.grad.clone() for p in gru.parameters())]
        results.append((out.detach(), h.detach(), grads))
    (o_ref, h_ref, g_ref), (o, h, g) = results
    torch.testing.assert_close(o, o_ref, rtol=1e-10, atol=1e-12)
    torch.testing.assert_close(h, h_ref, rtol=1e-10, atol=1e-12)
    for a, b in zip(g, g_ref, strict=True):
        torch.testing.assert_close(a, b, rtol=1e-9, atol=1e-11)
    if episode_len == 1:  # every step a start: no gradient reaches h0
        assert float(g[1].abs().max()) == 0.0
    with torch.inference_mode():  # the rollout path: no graph, same numbers
        o2, _ = masked_gru(gru, x.detach(), h0.detach(), first)
    torch.testing.assert_close(o2, o_ref)


def test_bench_train_reports_the_time_split_and_cache_misses(tmp_path):
    """`savn bench train` on the tiny setting: the warm-up updates run before the measured
    ones, and the JSON splits the time and counts the measured updates' cache misses."""
    from savn.cli import main

    cfg = tmp_path / "tiny.json"
    cfg.write_text(json.dumps(TINY))
    out = tmp_path / "train.json"
    argv = ["bench", "train", "--config", str(cfg), "--envs", "2", "--device", "cpu"]
    assert main([*argv, "--warmup", "2", "--updates", "2", "--out", str(out)]) == 0
    res = json.loads(out.read_text())
    assert res["updates"] == 2 and res["warmup_updates"] == 2
    frames = 2 * 2 * TINY["ppo"]["rollout_steps"]
    assert res["frames_per_s"] == pytest.approx(frames / res["total_s"])
    parts = res["env_s"] + res["act_s"] + res["update_s"]
    assert 0 < parts <= res["total_s"] * 1.001
    assert res["learner_frames_per_s"] >= res["frames_per_s"]
    # Every env step of every env looks its observation up in the RIR cache at least once
    # (measured: 1 to 9 lookups per env step in this setting), and after two warm-up updates
    # some lookups hit.
    assert res["cache_hits"] + res["cache_misses"] >= frames
    assert res["cache_hits"] > 0
