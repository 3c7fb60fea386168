"""The one PPO of savn (clipped surrogate, clipped value loss, entropy bonus, GAE advantages
normalised over the rollout, Adam with linear LR and clip decay, gradient clipping), for every
learned agent. Agents add their own loss terms through `policy.aux_losses`; the stop loss
(`ppo.stop_coef`) is the one training-time use of the privileged `on_target` flag. With the
supervised Stop head (`model.stop_head`), PPO sees the Stop logit detached: the surrogate, the
entropy bonus and the ratio move only the three moves, the stop loss alone moves Stop.

Distributed (`savn.rl.distributed`): `dist` averages each minibatch's gradients over the ranks
before clipping and normalises advantages with statistics over all ranks; one process, both
are the identity, so this file has one loop for both."""

from __future__ import annotations

import torch
from torch import nn
from torch.distributions import Categorical

from savn.models.policy import stop_loss as stop_loss_of
from savn.rl.distributed import Dist


def masked_mean(x: torch.Tensor, w: torch.Tensor) -> torch.Tensor:
    return (x * w).sum() / w.sum().clamp(min=1.0)


class PPO:
    def __init__(
        self, policy: nn.Module, cfg, total_updates: int, dist: Dist | None = None, forward=None
    ):
        """`forward`: the callable that runs `policy` (e.g. its `torch.compile`d version;
        default the policy itself)."""
        self.policy = policy
        self.forward = policy if forward is None else forward
        self.cfg = cfg
        self.dist = Dist() if dist is None else dist
        self.total_updates = max(1, int(total_updates))
        self.params = [p for p in policy.parameters() if p.requires_grad]
        self.optimizer = torch.optim.Adam(self.params, lr=cfg.lr, eps=cfg.adam_eps)

    def schedule(self, update: int) -> tuple[float, float]:
        """(lr, clip) for update number `update` (0-based): linear decay to 0 when enabled."""
        frac = 1.0 - update / self.total_updates
        lr = self.cfg.lr * frac if self.cfg.lr_decay else self.cfg.lr
        clip = self.cfg.clip * frac if self.cfg.clip_decay else self.cfg.clip
        return lr, clip

    def losses(self, mb: dict, clip: float) -> tuple[torch.Tensor, dict]:
        """The total loss of one minibatch and its terms (detached floats)."""
        cfg = self.cfg
        out = self.forward(mb["obs"], mb["h0"], mb["first"])
        w = mb["valid"].float()
        dist = Categorical(logits=out.ppo_logits.float())
        logp = dist.log_prob(mb["actions"])
        ratio = torch.exp(logp - mb["logprobs"])
        adv = mb["advantages"]
        pg = -torch.min(ratio * adv, ratio.clamp(1.0 - clip, 1.0 + clip) * adv)
        pg_loss = masked_mean(pg, w)
        v = out.value.float()
        v_err = (v - mb["returns"]).pow(2)
        if cfg.clip_value:
            v_clip = mb["values"] + (v - mb["values"]).clamp(-clip, clip)
            v_err = torch.max(v_err, (v_clip - mb["returns"]).pow(2))
        value_loss = 0.5 * masked_mean(v_err, w)
        entropy = masked_mean(dist.entropy(), w)
        loss = pg_loss + cfg.value_coef * value_loss - cfg.entropy_coef * entropy
        terms = {"pg_loss": pg_loss, "value_loss": value_loss, "entropy": entropy}
        head = getattr(self.policy, "goal_head", None)
        goal_coef = self.policy.goal_coef if head is not None else None
        loss = self._target_terms(out, mb, w, goal_coef, loss, terms)
        with torch.no_grad():
            log_ratio = logp - mb["logprobs"]
            terms["approx_kl"] = masked_mean((ratio - 1.0) - log_ratio, w)
            terms["clip_frac"] = masked_mean(((ratio - 1.0).abs() > clip).float(), w)
        return loss, {k: float(t.detach()) for k, t in terms.items()}

    def supervised_losses(self, mb: dict, goal_coef: float) -> tuple[torch.Tensor, dict]:
        """The warm-up's loss of one minibatch (`Trainer.warmup`): the privileged training
        targets only — goal head (`goal_coef` x MSE), Stop head (ppo.stop_coef x BCE) and the
        agent's own regulariser; no PPO term, so the actor's moves and the critic get no
        gradient."""
        out = self.forward(mb["obs"], mb["h0"], mb["first"])
        terms: dict = {}
        loss = self._target_terms(out, mb, mb["valid"].float(), goal_coef, 0.0, terms)
        return loss, {k: float(t.detach()) for k, t in terms.items()}

    def _target_terms(self, out, mb: dict, w, goal_coef, loss, terms: dict):
        """`loss` plus the terms both losses share — the stop loss (ppo.stop_coef), the goal
        head's (`goal_coef`, None: no goal head) and the agent's own — each also put in
        `terms`."""
        cfg = self.cfg
        if cfg.stop_coef > 0:
            stop_loss = masked_mean(stop_loss_of(out, mb["on_target"]), w)
            loss = loss + cfg.stop_coef * stop_loss
            terms["stop_loss"] = stop_loss
        if goal_coef is not None:
            goal_loss = masked_mean(self.policy.goal_loss(out, mb["obs"]["goal"]), w)
            loss = loss + goal_coef * goal_loss
            terms["goal_loss"] = goal_loss
        for name, term in self.policy.aux_losses(out, mb["obs"], mb["valid"]).items():
            loss = loss + term
            terms[name] = term
        return loss

    def update(self, storage, update: int, generator: torch.Generator) -> dict:
        cfg = self.cfg
        lr, clip = self.schedule(update)
        for g in self.optimizer.param_groups:
            g["lr"] = lr
        if cfg.norm_adv:
            valid = storage.valid
            a = storage.advantages[valid]
            stats = self.dist.mean_std(a)  # over every rank's rollout; None: < 2 values
            if stats is not None:
                storage.advantages[valid] = (a - stats[0]) / (stats[1] + 1e-5)
        self.policy.train()
        sums: dict[str, float] = {}
        count = 0
        grad_norm = 0.0
        for _ in range(cfg.epochs):
            for mb in storage.minibatches(cfg.num_minibatches, generator):
                loss, terms = self.losses(mb, clip)
                self.optimizer.zero_grad(set_to_none=True)
                loss.backward()
                self.dist.average_gradients(self.params)
                grad_norm += float(nn.utils.clip_grad_norm_(self.params, cfg.max_grad_norm))
                self.optimizer.step()
                for k, v in terms.items():
                    sums[k] = sums.get(k, 0.0) + v
                sums["loss"] = sums.get("loss", 0.0) + float(loss.detach())
                count += 1
        stats = {k: v / max(count, 1) for k, v in sums.items()}
        stats.update(lr=lr, clip=clip, grad_norm=grad_norm / max(count, 1))
        return stats
