"""Independent checks of the learning algorithm (#35): every expectation here is derived by a
route other than the code under test, so a wrong algorithm fails them.

- PPO's losses (`savn.rl.ppo.PPO.losses`) on a hand-made minibatch against a per-sample
  plain-python computation in float64 (clipped surrogate in all four clip cases, clipped value
  loss, entropy, the stop loss, the coefficients, the total), and their gradients against
  central finite differences of that reference.
- GAE (`RolloutStorage.compute_returns`) against a forward sum over explicit episode segments
  on a hand-worked trajectory with a Stop, a truncation and the next-step-autoreset transitions,
  plus the closed forms lambda = 0 (one-step TD) and lambda = 1 (discounted return - V).
- The advantage normalisation of `PPO.update` (valid steps only, unbiased std) and the linear
  LR / clip schedules, with exact numbers.
- The extractor agent's path: estimate = mask (.) mixture, the label reaching the U-Net, the
  policy's audio encoder reading the estimate (never the mixture); the disentangler-audio
  regulariser by hand.

The fake policy below returns fixed per-sample logits and values (looked up by a sample id in
the observation, so minibatch permutations do not matter): the numbers PPO sees are known.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from savn.config import PPOConfig
from savn.models.policy import PolicyOutput
from savn.rl.ppo import PPO
from savn.rl.storage import RolloutStorage
from torch import nn
from torch.nn import functional as F

# ---------------------------------------------------------------- the reference (plain python)


def ref_log_softmax(z: np.ndarray) -> np.ndarray:
    z = np.asarray(z, dtype=np.float64)
    m = z.max(axis=-1, keepdims=True)
    return z - m - np.log(np.exp(z - m).sum(axis=-1, keepdims=True))


def ref_ppo(b: dict, logits, value, clip: float, cfg, stop_logit=None) -> dict:
    """PPO's loss terms for one minibatch, one sample at a time in float64. `logits` [B, 4]
    (unnormalised), `value` [B]; `stop_logit` [B] (supervised Stop head) or None (the stop
    loss on the softmax's P(Stop))."""
    logits = np.asarray(logits, dtype=np.float64)
    value = np.asarray(value, dtype=np.float64)
    valid = np.asarray(b["valid"], dtype=bool)
    n = max(int(valid.sum()), 1)
    pg = vl = ent = stop = kl = cf = 0.0
    for i in range(len(valid)):
        if not valid[i]:
            continue
        lp = ref_log_softmax(logits[i])
        p = np.exp(lp)
        r = math.exp(lp[b["actions"][i]] - float(b["logprobs"][i]))
        a = float(b["advantages"][i])
        r_clipped = min(max(r, 1.0 - clip), 1.0 + clip)
        # The pessimistic (smaller) of the two surrogates, negated.
        pg += -min(r * a, r_clipped * a)
        v, v_old, ret = float(value[i]), float(b["values"][i]), float(b["returns"][i])
        err = (v - ret) ** 2
        if cfg.clip_value:
            v_c = v_old + min(max(v - v_old, -clip), clip)
            err = max(err, (v_c - ret) ** 2)
        vl += 0.5 * err
        ent += -float((p * lp).sum())
        y = float(b["on_target"][i])
        if stop_logit is None:
            p_stop = p[0]
        else:
            p_stop = 1.0 / (1.0 + math.exp(-float(stop_logit[i])))
        stop += -(y * math.log(p_stop) + (1.0 - y) * math.log(1.0 - p_stop))
        kl += (r - 1.0) - math.log(r)
        cf += float(abs(r - 1.0) > clip)
    t = {"pg_loss": pg / n, "value_loss": vl / n, "entropy": ent / n}
    t["loss"] = t["pg_loss"] + cfg.value_coef * t["value_loss"] - cfg.entropy_coef * t["entropy"]
    if cfg.stop_coef > 0:
        t["stop_loss"] = stop / n
        t["loss"] += cfg.stop_coef * t["stop_loss"]
    t["approx_kl"], t["clip_frac"] = kl / n, cf / n
    return t


class TablePolicy(nn.Module):
    """A policy whose logits / value / stop logit for a sample are parameters looked up by the
    sample's id (`obs["id"]`): PPO's inputs are exactly the table's numbers."""

    def __init__(self, logits, value, stop_logit=None):
        super().__init__()
        self.logit_table = nn.Parameter(torch.tensor(np.asarray(logits), dtype=torch.float32))
        self.value_table = nn.Parameter(torch.tensor(np.asarray(value), dtype=torch.float32))
        self.stop_table = None
        if stop_logit is not None:
            self.stop_table = nn.Parameter(
                torch.tensor(np.asarray(stop_logit), dtype=torch.float32)
            )

    def forward(self, obs, h0, first):
        ids = obs["id"].long()
        logp = F.log_softmax(self.logit_table[ids], dim=-1)
        value = self.value_table[ids]
        if self.stop_table is None:
            return PolicyOutput(logp, value, h0, ppo_logits=logp)
        # The supervised head's layout (policy.py): Stop a Bernoulli, the moves a softmax given
        # "not Stop", the Stop logit detached for PPO. The table's column 0 is unused here.
        s = self.stop_table[ids]
        moves = F.log_softmax(self.logit_table[ids][:, 1:], dim=-1)

        def joint(x):
            return torch.cat([F.logsigmoid(x)[:, None], F.logsigmoid(-x)[:, None] + moves], 1)

        return PolicyOutput(joint(s), value, h0, ppo_logits=joint(s.detach()), stop_logit=s)

    def aux_losses(self, out, obs, valid):
        return {}


def ppo_cfg(**kw) -> PPOConfig:
    base = dict(
        clip=0.2,
        clip_value=True,
        value_coef=0.7,
        entropy_coef=0.3,
        stop_coef=0.4,
        lr=0.01,
        lr_decay=True,
        clip_decay=True,
        epochs=1,
        num_minibatches=1,
        norm_adv=False,
        max_grad_norm=1e9,
    )
    base.update(kw)
    return PPOConfig(**base)


# The hand-made minibatch (clip 0.2). Per sample: the target ratio pi/pi_old and advantage,
# chosen so that each of the four cases of the clipped surrogate occurs, and old values /
# returns / new values so that the clipped value error wins on some samples and loses on
# others. Sample 6 is an invalid (autoreset) step with absurd numbers: it must count nowhere.
#   i  ratio  adv   surrogate taken          value: v_old  v    R     error taken
#   0  0.5    +1    unclipped  0.5  (<0.8)          0.0    1.0  1.0   clipped  0.64
#   1  1.5    +1    clipped    1.2  (<1.5)          0.0    0.5  0.0   unclipped 0.25
#   2  0.5    -1    clipped   -0.8  (<-0.5)         1.0    1.1  2.0   inside    0.81
#   3  1.5    -2    unclipped -3.0  (<-2.4)         0.5   -0.5 -1.0   clipped  1.69
#   4  1.1    +0.5  inside     0.55                 0.0    0.0  0.3   inside    0.09
#   5  0.9    -0.3  inside    -0.27                -1.0   -1.5 -3.0   clipped  3.24
RATIO = [0.5, 1.5, 0.5, 1.5, 1.1, 0.9, 3.0]
ADV = [1.0, 1.0, -1.0, -2.0, 0.5, -0.3, 100.0]
V_OLD = [0.0, 0.0, 1.0, 0.5, 0.0, -1.0, 0.0]
V_NEW = [1.0, 0.5, 1.1, -0.5, 0.0, -1.5, 50.0]
RET = [1.0, 0.0, 2.0, -1.0, 0.3, -3.0, -50.0]
ON_TARGET = [True, False, False, True, False, True, True]
ACTIONS = [0, 1, 2, 3, 1, 0, 2]
LOGITS = [
    [0.3, -0.2, 0.1, 0.0],
    [1.0, 0.5, -0.5, 0.2],
    [-0.4, 0.0, 0.9, -1.2],
    [0.2, 0.2, -0.3, 1.1],
    [0.0, 0.0, 0.0, 0.0],
    [2.0, -1.0, 0.5, 0.1],
    [5.0, -5.0, 0.0, 0.0],
]
STOP_LOGIT = [0.4, -1.3, 0.0, 2.2, -0.5, 1.0, 3.0]
# By hand from the table: the six valid pessimistic surrogates, negated, and their mean; the
# six value errors' half-mean.
PG_BY_HAND = (-0.5 - 1.2 + 0.8 + 3.0 - 0.55 + 0.27) / 6
VALUE_BY_HAND = 0.5 * (0.64 + 0.25 + 0.81 + 1.69 + 0.09 + 3.24) / 6


def hand_batch(logits=LOGITS, stop_logit=None) -> dict:
    """The minibatch of the table, with old log-probs set so the ratios are RATIO under
    `logits` (and under the supervised layout when `stop_logit` is given)."""
    lg = np.asarray(logits, dtype=np.float64)
    if stop_logit is None:
        lp = ref_log_softmax(lg)
    else:
        s = np.asarray(stop_logit, dtype=np.float64)
        moves = ref_log_softmax(lg[:, 1:])
        log_go = -np.logaddexp(0.0, s)
        lp = np.concatenate([(-np.logaddexp(0.0, -s))[:, None], log_go[:, None] + moves], 1)
    b = len(RATIO)
    logp = lp[np.arange(b), ACTIONS]
    old = (logp - np.log(RATIO)).astype(np.float32)
    return {
        "obs": {"id": torch.arange(b)},
        "h0": torch.zeros(b, 1),
        "first": torch.ones(1, b, dtype=torch.bool),
        "valid": torch.tensor([True] * 6 + [False]),
        "on_target": torch.tensor(ON_TARGET),
        "actions": torch.tensor(ACTIONS),
        "logprobs": torch.from_numpy(old),
        "values": torch.tensor(V_OLD),
        "advantages": torch.tensor(ADV),
        "returns": torch.tensor(RET),
    }


def as_ref_batch(mb: dict) -> dict:
    return {k: v.numpy() for k, v in mb.items() if k not in ("obs", "h0", "first")}


def supervised_logits(logits, stop_logit):
    """The joint log-probabilities of the supervised layout, as unnormalised logits."""
    lg = np.asarray(logits, dtype=np.float64)
    s = np.asarray(stop_logit, dtype=np.float64)
    moves = ref_log_softmax(lg[:, 1:])
    return np.concatenate(
        [(-np.logaddexp(0.0, -s))[:, None], -np.logaddexp(0.0, s)[:, None] + moves], 1
    )


# ------------------------------------------------------------------------------ PPO losses


def test_hand_table_matches_the_reference():
    """The table's hand-worked surrogate and value numbers are what the reference computes
    (the reference itself checked against arithmetic done on paper)."""
    mb = hand_batch()
    t = ref_ppo(as_ref_batch(mb), LOGITS, V_NEW, 0.2, ppo_cfg())
    assert t["pg_loss"] == pytest.approx(PG_BY_HAND, abs=1e-6)
    assert t["value_loss"] == pytest.approx(VALUE_BY_HAND, abs=1e-6)
    assert t["clip_frac"] == pytest.approx(4 / 6)


@pytest.mark.parametrize("clip_value", [True, False])
@pytest.mark.parametrize("stop_coef", [0.4, 0.0])
def test_ppo_loss_terms_match_an_independent_computation(clip_value, stop_coef):
    cfg = ppo_cfg(clip_value=clip_value, stop_coef=stop_coef)
    mb = hand_batch()
    ppo = PPO(TablePolicy(LOGITS, V_NEW), cfg, 10)
    loss, terms = ppo.losses(mb, 0.2)
    want = ref_ppo(as_ref_batch(mb), LOGITS, V_NEW, 0.2, cfg)
    assert ("stop_loss" in terms) == (stop_coef > 0)
    for k in ("pg_loss", "value_loss", "entropy", "stop_loss", "approx_kl", "clip_frac"):
        if k in want and (k != "stop_loss" or stop_coef > 0):
            assert terms[k] == pytest.approx(want[k], rel=1e-5, abs=1e-6), k
    assert float(loss.detach()) == pytest.approx(want["loss"], rel=1e-5, abs=1e-6)
    if clip_value:
        assert terms["value_loss"] == pytest.approx(VALUE_BY_HAND, rel=1e-5)
    else:  # the plain half mean squared error
        plain = 0.5 * np.mean((np.array(V_NEW[:6]) - np.array(RET[:6])) ** 2)
        assert terms["value_loss"] == pytest.approx(plain, rel=1e-5)
    assert terms["pg_loss"] == pytest.approx(PG_BY_HAND, rel=1e-5)


def test_ppo_coefficients_enter_the_total_with_their_signs():
    """Total = pg + value_coef * value - entropy_coef * entropy + stop_coef * stop, each
    coefficient checked by moving it alone (a higher entropy must lower the loss)."""
    mb = hand_batch()

    def total(**kw):
        loss, terms = PPO(TablePolicy(LOGITS, V_NEW), ppo_cfg(**kw), 10).losses(mb, 0.2)
        return float(loss.detach()), terms

    base, t = total()
    assert t["entropy"] > 0
    assert total(value_coef=1.7)[0] - base == pytest.approx(t["value_loss"], rel=1e-5)
    assert total(entropy_coef=1.3)[0] - base == pytest.approx(-t["entropy"], rel=1e-5)
    assert total(stop_coef=1.4)[0] - base == pytest.approx(t["stop_loss"], rel=1e-5)
    only_pg = total(value_coef=0.0, entropy_coef=0.0, stop_coef=0.0)[0]
    assert only_pg == pytest.approx(PG_BY_HAND, rel=1e-5)


def test_ppo_supervised_stop_head_terms():
    """With a Stop logit (the supervised head) the stop loss is the Bernoulli BCE on
    sigmoid(s), and the surrogate uses the joint log-probabilities."""
    cfg = ppo_cfg()
    mb = hand_batch(stop_logit=STOP_LOGIT)
    ppo = PPO(TablePolicy(LOGITS, V_NEW, STOP_LOGIT), cfg, 10)
    loss, terms = ppo.losses(mb, 0.2)
    joint = supervised_logits(LOGITS, STOP_LOGIT)
    want = ref_ppo(as_ref_batch(mb), joint, V_NEW, 0.2, cfg, stop_logit=STOP_LOGIT)
    for k in ("pg_loss", "value_loss", "entropy", "stop_loss"):
        assert terms[k] == pytest.approx(want[k], rel=1e-5, abs=1e-6), k
    assert float(loss.detach()) == pytest.approx(want["loss"], rel=1e-5)


def _fd_grad(f, x: np.ndarray, h: float = 1e-6) -> np.ndarray:
    g = np.zeros_like(x, dtype=np.float64)
    for idx in np.ndindex(x.shape):
        xp, xm = x.astype(np.float64), x.astype(np.float64)
        xp[idx] += h
        xm[idx] -= h
        g[idx] = (f(xp) - f(xm)) / (2 * h)
    return g


def test_ppo_gradients_match_finite_differences_of_the_reference():
    """d loss / d (logits, values) equals central differences of the reference: a clipped
    sample gives the policy no gradient, a detached ratio or value would give none at all, an
    invalid step none either (tolerance: float32 autograd against float64 differences)."""
    cfg = ppo_cfg()
    mb = hand_batch()
    rb = as_ref_batch(mb)
    pol = TablePolicy(LOGITS, V_NEW)
    loss, _ = PPO(pol, cfg, 10).losses(mb, 0.2)
    loss.backward()
    lg, vn = np.array(LOGITS, dtype=np.float64), np.array(V_NEW, dtype=np.float64)
    g_logits = _fd_grad(lambda z: ref_ppo(rb, z, vn, 0.2, cfg)["loss"], lg)
    g_value = _fd_grad(lambda v: ref_ppo(rb, lg, v, 0.2, cfg)["loss"], vn)
    np.testing.assert_allclose(pol.logit_table.grad.numpy(), g_logits, atol=2e-5)
    np.testing.assert_allclose(pol.value_table.grad.numpy(), g_value, atol=2e-5)
    assert np.all(pol.logit_table.grad[6].numpy() == 0) and pol.value_table.grad[6] == 0
    # The surrogate alone: samples 1 and 2 are clipped (no gradient), 0 and 3 are not.
    pol.zero_grad()
    loss, _ = PPO(pol, ppo_cfg(value_coef=0, entropy_coef=0, stop_coef=0), 10).losses(mb, 0.2)
    loss.backward()
    g = pol.logit_table.grad.abs().sum(dim=1).numpy()
    assert g[1] == 0 and g[2] == 0 and min(g[0], g[3], g[4], g[5]) > 1e-3


# ---------------------------------------------------------------------------------- GAE

GAMMA, LAM = 0.9, 0.8

# A hand-made rollout of T = 6 steps, 3 envs (next-step autoreset, storage.py's doc):
#   env 0: steps 0, 1, 2 play an episode that ends by Stop (terminated) at 2; step 3 is the
#          reset transition (invalid); 4, 5 start a new episode cut by the rollout's end.
#   env 1: the episode is truncated (time limit) at step 1; step 2 is invalid; 3..5 a new
#          episode that is terminated at its last step 5.
#   env 2: the same as env 0 but truncated instead of terminated at step 2.
T, N = 6, 3
REWARDS = [
    [0.1, -0.2, 0.3],
    [0.5, 1.0, 0.0],
    [2.0, 7.0, 0.4],  # env 1's 7.0: the reset transition's reward, ignored
    [9.0, -0.3, 0.2],  # env 0's 9.0: likewise
    [0.0, 0.6, -0.1],
    [-0.4, 1.5, 0.7],
]
VALUES = [
    [0.2, 0.1, -0.3],
    [0.4, 0.3, 0.1],
    [-0.1, 0.8, 0.6],
    [1.2, 0.5, 0.9],
    [0.3, -0.2, 0.2],
    [0.6, 0.4, -0.5],
]
LAST_VALUE = [0.7, 5.0, -0.2]  # env 1's: after a Stop, never read
TERM = {(2, 0), (5, 1)}
TRUNC = {(1, 1), (2, 2)}
INVALID = {(3, 0), (2, 1), (3, 2)}


def hand_storage(rewards=REWARDS, values=VALUES, term=TERM, trunc=TRUNC, invalid=INVALID):
    st = RolloutStorage(T, N, {"id": ((), torch.long)}, 1, "cpu")
    st.rewards.copy_(torch.tensor(rewards))
    st.values.copy_(torch.tensor(values))
    st.valid.fill_(True)
    for t, i in invalid:
        st.valid[t, i] = False
    for t, i in term:
        st.terminated[t, i] = True
    for t, i in trunc:
        st.truncated[t, i] = True
    st.obs["id"].copy_(torch.arange(T * N).view(T, N))
    return st


def ref_gae(gamma, lam, rewards=REWARDS, values=VALUES, term=TERM, trunc=TRUNC, invalid=INVALID,
            last_value=LAST_VALUE):  # fmt: skip
    """Advantages by the forward definition A_t = sum_k (gamma lam)^k delta_{t+k} over each
    episode segment of each env. delta at a segment's last step: r - V after a Stop, r +
    gamma V(next observation) - V after a truncation or at the rollout's end, where the next
    observation's value is the one stored at the following (reset) step, or `last_value`."""
    adv = np.zeros((T, N))
    for i in range(N):
        segments, cur = [], []
        for t in range(T):
            if (t, i) in invalid:
                continue
            cur.append(t)
            if (t, i) in term or (t, i) in trunc:
                segments.append(cur)
                cur = []
        if cur:
            segments.append(cur)
        for seg in segments:
            deltas = []
            for j, t in enumerate(seg):
                if j + 1 < len(seg):
                    nxt = gamma * values[t + 1][i]
                elif (t, i) in term:
                    nxt = 0.0
                else:  # truncated, or cut by the rollout
                    nxt = gamma * (values[t + 1][i] if t + 1 < T else last_value[i])
                deltas.append(rewards[t][i] + nxt - values[t][i])
            for j, t in enumerate(seg):
                adv[t, i] = sum((gamma * lam) ** k * d for k, d in enumerate(deltas[j:]))
    return adv


def test_gae_matches_a_forward_sum_over_episode_segments():
    st = hand_storage()
    st.compute_returns(torch.tensor(LAST_VALUE), GAMMA, LAM)
    want = ref_gae(GAMMA, LAM)
    np.testing.assert_allclose(st.advantages.numpy(), want, rtol=1e-5, atol=1e-6)
    valid = st.valid.numpy()
    np.testing.assert_allclose(
        st.returns.numpy()[valid], (want + np.array(VALUES))[valid], rtol=1e-5, atol=1e-6
    )
    for t, i in INVALID:  # the reset transitions carry no advantage
        assert st.advantages[t, i] == 0.0
    # By hand, the ends of the episodes (gamma 0.9):
    # env 0, Stop at 2: A_2 = r_2 - V_2 = 2.0 + 0.1 (no bootstrap from the reset step's 1.2).
    assert float(st.advantages[2, 0]) == pytest.approx(2.1, abs=1e-6)
    # env 2, truncated at 2: A_2 = r_2 + 0.9 V(obs_3) - V_2 = 0.4 + 0.81 - 0.6.
    assert float(st.advantages[2, 2]) == pytest.approx(0.61, abs=1e-6)
    # env 1, truncated at 1: A_1 = 1.0 + 0.9 * 0.8 - 0.3; its Stop at 5: A_5 = 1.5 - 0.4.
    assert float(st.advantages[1, 1]) == pytest.approx(1.42, abs=1e-6)
    assert float(st.advantages[5, 1]) == pytest.approx(1.1, abs=1e-6)
    # env 0 at 5, cut by the rollout: A_5 = -0.4 + 0.9 * 0.7 - 0.6.
    assert float(st.advantages[5, 0]) == pytest.approx(-0.37, abs=1e-6)
    # ... and one step inside an episode: A_4 = delta_4 + 0.72 * A_5, delta_4 = 0 + 0.54 - 0.3.
    assert float(st.advantages[4, 0]) == pytest.approx(0.24 + 0.72 * -0.37, abs=1e-6)


def test_gae_lambda_closed_forms():
    """lambda = 0: the one-step TD error; lambda = 1: the discounted return to the segment's
    end (bootstrapped where the reference says so) minus V. And lambda matters: the
    advantages for 0.8 lie strictly between, not equal to either."""
    st = hand_storage()
    st.compute_returns(torch.tensor(LAST_VALUE), GAMMA, 0.0)
    a0 = st.advantages.numpy().copy()
    r, v = np.array(REWARDS), np.array(VALUES)
    # env 0 at t = 0: r_0 + 0.9 V_1 - V_0
    assert a0[0, 0] == pytest.approx(0.1 + 0.9 * 0.4 - 0.2, abs=1e-6)
    st.compute_returns(torch.tensor(LAST_VALUE), GAMMA, 1.0)
    a1 = st.advantages.numpy().copy()
    # env 0 at t = 0: the Monte-Carlo return of the terminated episode minus V_0.
    mc = r[0, 0] + 0.9 * r[1, 0] + 0.81 * r[2, 0]
    assert a1[0, 0] == pytest.approx(mc - v[0, 0], abs=1e-6)
    # env 2 at t = 0: the truncated episode's return bootstraps from V(obs_3) = 0.9.
    mc2 = r[0, 2] + 0.9 * r[1, 2] + 0.81 * r[2, 2] + 0.729 * v[3, 2]
    assert a1[0, 2] == pytest.approx(mc2 - v[0, 2], abs=1e-6)
    np.testing.assert_allclose(a0, ref_gae(GAMMA, 0.0), atol=1e-6)
    np.testing.assert_allclose(a1, ref_gae(GAMMA, 1.0), atol=1e-6)
    st.compute_returns(torch.tensor(LAST_VALUE), GAMMA, LAM)
    am = st.advantages.numpy()
    assert np.abs(am - a0).max() > 0.1 and np.abs(am - a1).max() > 0.1


def test_gae_truncation_bootstraps_and_termination_does_not():
    """The same rollout with env 0's Stop turned into a truncation (and env 2's truncation
    into a Stop) changes exactly those episodes' advantages, by gamma^k lambda^k gamma V."""
    base = hand_storage()
    base.compute_returns(torch.tensor(LAST_VALUE), GAMMA, LAM)
    swapped = hand_storage(term={(2, 2), (5, 1)}, trunc={(1, 1), (2, 0)})
    swapped.compute_returns(torch.tensor(LAST_VALUE), GAMMA, LAM)
    d = (swapped.advantages - base.advantages).numpy()
    v = np.array(VALUES)
    for k, t in enumerate((2, 1, 0)):  # env 0 gains gamma V(obs_3), discounted back
        assert d[t, 0] == pytest.approx((GAMMA * LAM) ** k * GAMMA * v[3, 0], abs=1e-6)
        assert d[t, 2] == pytest.approx(-((GAMMA * LAM) ** k) * GAMMA * v[3, 2], abs=1e-6)
    assert np.all(d[:, 1] == 0) and np.all(d[3:, [0, 2]] == 0)


def test_gae_chain_is_cut_at_an_episode_end_whatever_the_next_episode_holds():
    """Rewards and values of the next episode (and of the reset step) do not reach a
    terminated episode's advantages; a truncated one sees only V at the reset step."""
    a = hand_storage()
    a.compute_returns(torch.tensor(LAST_VALUE), GAMMA, LAM)
    r = np.array(REWARDS)
    v = np.array(VALUES)
    r[3:, 0] += 100.0  # env 0: the reset step and the next episode
    v[4:, 0] -= 50.0
    v[3, 0] += 10.0  # V(obs_3): read by no one (a Stop ended the episode)
    b = hand_storage(rewards=r.tolist(), values=v.tolist())
    b.compute_returns(torch.tensor(LAST_VALUE), GAMMA, LAM)
    assert torch.equal(a.advantages[:3, 0], b.advantages[:3, 0])
    assert not torch.equal(a.advantages[4:, 0], b.advantages[4:, 0])


# ------------------------------------------------ advantage normalisation and schedules


def _table_for_storage(st: RolloutStorage, seed: int = 0):
    """Logits / values for every (t, env) of `st` (by id), old log-probs making the ratios
    known, and the storage's actions filled."""
    g = np.random.default_rng(seed)
    logits = g.normal(size=(T * N, 4))
    value = g.normal(size=T * N)
    actions = g.integers(0, 4, size=T * N)
    ratio = g.uniform(0.6, 1.4, size=T * N)
    logp = ref_log_softmax(logits)[np.arange(T * N), actions]
    st.actions.copy_(torch.from_numpy(actions).view(T, N))
    st.logprobs.copy_(torch.from_numpy((logp - np.log(ratio)).astype(np.float32)).view(T, N))
    st.on_target.copy_(torch.from_numpy(g.random(T * N) < 0.3).view(T, N))
    return logits, value


def _storage_as_ref_batch(st: RolloutStorage) -> dict:
    return {
        "valid": st.valid.flatten().numpy(),
        "on_target": st.on_target.flatten().numpy(),
        "actions": st.actions.flatten().numpy(),
        "logprobs": st.logprobs.flatten().numpy(),
        "values": st.values.flatten().numpy(),
        "advantages": st.advantages.flatten().numpy(),
        "returns": st.returns.flatten().numpy(),
    }


def test_advantages_are_normalised_over_the_valid_steps_only():
    st = hand_storage()
    st.compute_returns(torch.tensor(LAST_VALUE), GAMMA, LAM)
    logits, value = _table_for_storage(st)
    raw = st.advantages.numpy().copy()
    valid = st.valid.numpy()
    a = raw[valid]
    want = raw.copy()
    want[valid] = (a - a.mean()) / (a.std(ddof=1) + 1e-5)  # unbiased std, as documented
    cfg = ppo_cfg(norm_adv=True, clip=0.25, clip_decay=False)
    ref = ref_ppo({**_storage_as_ref_batch(st), "advantages": want.flatten()}, logits, value, 0.25,
                  cfg)  # fmt: skip
    stats = PPO(TablePolicy(logits, value), cfg, 10).update(st, 0, torch.Generator().manual_seed(0))
    np.testing.assert_allclose(st.advantages.numpy(), want, rtol=1e-5, atol=1e-6)
    assert np.all(st.advantages.numpy()[~valid] == 0)
    v = st.advantages.numpy()[valid]
    assert v.mean() == pytest.approx(0.0, abs=1e-6) and v.std(ddof=1) == pytest.approx(1.0, 1e-4)
    # One epoch, one minibatch: the logged terms are those of the normalised advantages.
    assert stats["pg_loss"] == pytest.approx(ref["pg_loss"], rel=1e-5, abs=1e-6)
    assert stats["loss"] == pytest.approx(ref["loss"], rel=1e-5, abs=1e-6)
    # norm_adv off: the advantages are left as GAE made them.
    st2 = hand_storage()
    st2.compute_returns(torch.tensor(LAST_VALUE), GAMMA, LAM)
    _table_for_storage(st2)
    PPO(TablePolicy(logits, value), ppo_cfg(), 10).update(st2, 0, torch.Generator())
    np.testing.assert_array_equal(st2.advantages.numpy(), raw)


@pytest.mark.parametrize(
    "update, lr, clip",
    [(0, 0.01, 0.3), (2, 0.0075, 0.225), (6, 0.0025, 0.075), (7, 0.00125, 0.0375)],
)
def test_lr_and_clip_decay_linearly_to_zero(update, lr, clip):
    ppo = PPO(TablePolicy(LOGITS, V_NEW), ppo_cfg(lr=0.01, clip=0.3), 8)
    got = ppo.schedule(update)
    assert got == pytest.approx((lr, clip), rel=1e-12)
    fixed = PPO(TablePolicy(LOGITS, V_NEW), ppo_cfg(lr=0.01, clip=0.3, lr_decay=False,
                                                    clip_decay=False), 8)  # fmt: skip
    assert fixed.schedule(update) == (0.01, 0.3)
    only_lr = PPO(TablePolicy(LOGITS, V_NEW), ppo_cfg(lr=0.01, clip=0.3, clip_decay=False), 8)
    assert only_lr.schedule(update) == pytest.approx((lr, 0.3), rel=1e-12)


def test_update_applies_the_scheduled_lr_and_clip():
    """Update 2 of 8: Adam's first step moves each parameter with a gradient by lr * g /
    (|g| + eps) = the scheduled lr (|g| >> eps; the value clip off, so every valid step's value
    has a gradient); the surrogate is clipped at the scheduled
    clip (a ratio of 1.25 lies between 0.225 and the initial 0.3); stats report both."""
    st = hand_storage()
    st.compute_returns(torch.tensor(LAST_VALUE), GAMMA, LAM)
    logits, value = _table_for_storage(st)
    st.logprobs[0, 0] = float(ref_log_softmax(logits[0])[int(st.actions[0, 0])] - np.log(1.25))
    cfg = ppo_cfg(lr=0.01, clip=0.3, adam_eps=1e-12, clip_value=False)
    pol = TablePolicy(logits, value)
    before = pol.value_table.detach().clone()
    ref = ref_ppo(_storage_as_ref_batch(st), logits, value, 0.225, cfg)
    ref_unscheduled = ref_ppo(_storage_as_ref_batch(st), logits, value, 0.3, cfg)
    assert abs(ref["pg_loss"] - ref_unscheduled["pg_loss"]) > 1e-4
    stats = PPO(pol, cfg, 8).update(st, 2, torch.Generator().manual_seed(0))
    assert stats["lr"] == pytest.approx(0.0075) and stats["clip"] == pytest.approx(0.225)
    assert stats["pg_loss"] == pytest.approx(ref["pg_loss"], rel=1e-5, abs=1e-6)
    step = (pol.value_table.detach() - before).abs()
    moved = st.valid.flatten()
    torch.testing.assert_close(step[moved], torch.full((int(moved.sum()),), 0.0075))
    assert torch.all(step[~moved] == 0)  # invalid steps: no gradient, no move


# ------------------------------------------------------------------- the extractor's path

AUDIO = (2, 65, 26)


def _extractor_agent(seed=0):
    from savn.config import ModelConfig
    from savn.models.policy import ExtractorAgent
    from savn.models.unet import UNetExtractor

    torch.manual_seed(seed)
    cfg = ModelConfig(agent="extractor", visual=[], hidden_size=32)
    agent = ExtractorAgent(cfg, {"audio": AUDIO}, 10, UNetExtractor(10, base=8)).eval()
    return agent


def _audio_obs(b=4, seed=0, classes=(0, 3, 5, 9)):
    g = torch.Generator().manual_seed(seed)
    return {
        "audio": torch.rand(b, *AUDIO, generator=g) * 2.0,
        "target_class": torch.tensor(classes[:b]),
        "classes_present": torch.ones(b, 10),
    }


def _run(agent, obs):
    b = len(obs["target_class"])
    with torch.no_grad():
        return agent(obs, agent.initial_state(b, "cpu"), torch.ones(1, b, dtype=torch.bool))


def _manual_policy(agent, audio_in: torch.Tensor):
    """The recurrent policy on `audio_in` by its parts: audio CNN -> one GRU step from a zero
    state -> the supervised Stop head's joint log-probabilities, and the critic."""
    with torch.no_grad():
        a = agent.audio(audio_in).float()
        h = torch.zeros(1, len(a), agent.hidden_size)
        out, _ = agent.gru(a[None], h)
        z = out[0]
        raw = agent.actor(z)
        s = raw[:, 0]
        moves = F.log_softmax(raw[:, 1:], dim=-1)
        logp = torch.cat([F.logsigmoid(s)[:, None], F.logsigmoid(-s)[:, None] + moves], 1)
        return logp, agent.critic(z).squeeze(-1)


def test_estimate_is_the_unets_mask_times_the_mixture():
    agent = _extractor_agent()
    obs = _audio_obs()
    est = agent.estimate(obs).numpy()
    with torch.no_grad():
        mask = agent.extractor.mask(obs["audio"], obs["target_class"]).numpy()
    mix = obs["audio"].numpy()
    np.testing.assert_allclose(est, mask * mix, rtol=1e-6, atol=1e-7)
    # Not a pass-through: the untrained mask is far from 1 (sigmoid * 4 around 2).
    assert np.abs(est - mix).mean() > 0.1 * np.abs(mix).mean()
    # A known mask (the U-Net's replaced): the estimate is that mask times the mixture.
    known = torch.rand(mix.shape, generator=torch.Generator().manual_seed(7)) * 3.0
    agent.extractor.mask = lambda m, c: known
    np.testing.assert_allclose(agent.estimate(obs).numpy(), known.numpy() * mix, rtol=1e-6)


def test_the_class_label_reaches_the_unet_and_changes_the_mask():
    """The U-Net's first layer sees [mixture, (class + 1) / 10 everywhere], zero-padded to
    72 x 32; a different target class gives a different mask and a different estimate."""
    agent = _extractor_agent()
    obs = _audio_obs()
    seen = []
    hook = agent.extractor.down[0].register_forward_pre_hook(lambda m, x: seen.append(x[0]))
    est = agent.estimate(obs)
    hook.remove()
    x = seen[0]
    assert x.shape == (4, 3, 72, 32)
    torch.testing.assert_close(x[:, :2, :65, :26], obs["audio"])
    for i, c in enumerate(obs["target_class"].tolist()):
        assert torch.all(x[i, 2, :65, :26] == (c + 1) / 10)
    assert torch.all(x[:, :, 65:] == 0) and torch.all(x[:, :, :, 26:] == 0)
    other = {**obs, "target_class": torch.tensor([1, 7, 2, 4])}
    est2 = agent.estimate(other)
    diff = (est - est2).abs().amax(dim=(1, 2, 3))
    assert torch.all(diff > 1e-3), diff  # every sample's estimate moved with its label


def test_the_policy_hears_the_estimate_not_the_mixture():
    """With the U-Net's mask replaced by one that is 0 on the low half of the frequencies, a
    change of the mixture there changes nothing the policy outputs; a change elsewhere does.
    The output is the audio CNN -> GRU -> heads on mask (.) mixture, computed by parts."""
    agent = _extractor_agent()
    obs = _audio_obs()
    mask = torch.full((4, *AUDIO), 1.5)
    mask[:, :, :32] = 0.0
    agent.extractor.mask = lambda m, c: mask
    out = _run(agent, obs)
    logp, value = _manual_policy(agent, mask * obs["audio"])
    torch.testing.assert_close(out.logits, logp, rtol=1e-5, atol=1e-6)
    torch.testing.assert_close(out.value, value, rtol=1e-5, atol=1e-6)
    hidden = {**obs, "audio": obs["audio"].clone()}
    hidden["audio"][:, :, :32] += 5.0  # where the mask is 0
    same = _run(agent, hidden)
    assert torch.equal(same.logits, out.logits) and torch.equal(same.value, out.value)
    heard = {**obs, "audio": obs["audio"].clone()}
    heard["audio"][:, :, 40:] += 5.0  # where the mask passes 1.5x
    moved = _run(agent, heard)
    assert (moved.logits - out.logits).abs().max() > 1e-6
    assert (moved.value - out.value).abs().max() > 1e-4


def test_the_policy_reads_the_stored_estimate_when_there_is_one():
    """In the PPO update the estimate comes from storage (`audio_est`): the output is the
    policy on that tensor, whatever the mixture, and the U-Net is not run."""
    agent = _extractor_agent()
    obs = _audio_obs()
    est = torch.rand(4, *AUDIO, generator=torch.Generator().manual_seed(3))

    def unreachable(*a):
        raise AssertionError("the U-Net ran although the estimate was stored")

    agent.extractor.mask = unreachable
    out = _run(agent, {**obs, "audio_est": est, "audio": torch.zeros(4, *AUDIO)})
    logp, value = _manual_policy(agent, est)
    torch.testing.assert_close(out.logits, logp, rtol=1e-5, atol=1e-6)
    torch.testing.assert_close(out.value, value, rtol=1e-5, atol=1e-6)


def test_disentangler_audio_regulariser_by_hand():
    """alpha * mean over valid samples of sum over absent classes of ||audio block||^2, on the
    audio encoder's output (recomputed here by calling the encoder), and only the target
    class's block reaches the GRU."""
    from savn.config import ModelConfig
    from savn.models.policy import DisentanglerAudio

    torch.manual_seed(0)
    cfg = ModelConfig(agent="disentangler-audio", visual=[], hidden_size=32, class_block=8,
                      alpha=0.3)  # fmt: skip
    agent = DisentanglerAudio(cfg, {"audio": AUDIO}, 10).eval()
    obs = _audio_obs(b=4)
    present = np.zeros((4, 10), dtype=np.float32)
    for i, cls in enumerate([(0, 2), (3, 7, 8), (5,), tuple(range(10))]):
        present[i, list(cls)] = 1
    obs["classes_present"] = torch.from_numpy(present)
    obs["target_class"] = torch.tensor([2, 3, 5, 9])
    out = _run(agent, obs)
    with torch.no_grad():
        feats = agent.audio(obs["audio"]).float().numpy().reshape(4, 10, 8)
    np.testing.assert_allclose(out.extras["audio"].numpy().reshape(4, 10, 8), feats, rtol=1e-6)
    valid = np.array([True, False, True, True])
    pen = [sum((feats[i, c] ** 2).sum() for c in range(10) if present[i, c] == 0) for i in range(4)]
    want = 0.3 * sum(p for p, v in zip(pen, valid, strict=True) if v) / valid.sum()
    assert pen[3] == 0 and min(pen[:3]) > 0
    got = agent.aux_losses(out, obs, torch.from_numpy(valid))["disentangle"]
    assert float(got) == pytest.approx(want, rel=1e-5)
    # Its gradient reaches the audio encoder: d/d feats = 2 alpha feats on absent blocks / n.
    feats_t = agent.audio(obs["audio"]).float()
    feats_t.retain_grad()
    out_g = PolicyOutput(out.logits, out.value, out.hidden, {"audio": feats_t})
    agent.aux_losses(out_g, obs, torch.from_numpy(valid))["disentangle"].backward()
    absent = np.repeat(1.0 - present, 8, axis=1) * valid[:, None]
    want_grad = 2 * 0.3 * feats.reshape(4, 80) * absent / valid.sum()
    np.testing.assert_allclose(feats_t.grad.numpy(), want_grad, rtol=1e-5, atol=1e-8)
    assert float(agent.audio.net[-2].weight.grad.abs().sum()) > 0  # the encoder's last Linear
    # The GRU input is the target block: features of other blocks change nothing.
    fixed = torch.from_numpy(feats.reshape(4, 80).copy())
    agent.audio.forward = lambda x: fixed
    ref = _run(agent, obs)
    fixed[:, :16] += 3.0  # blocks 0 and 1: no sample's target
    same = _run(agent, obs)
    assert torch.equal(same.logits, ref.logits) and torch.equal(same.value, ref.value)
    fixed[0, 16:24] += 3.0  # sample 0's target block (class 2)
    moved = _run(agent, obs)
    assert (moved.value[0] - ref.value[0]).abs() > 1e-4
    assert torch.equal(moved.value[1:], ref.value[1:])
