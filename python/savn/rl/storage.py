"""Rollout storage of the recurrent PPO: [T, N] steps of N envs, the GRU state at the
rollout's start, and GAE.

Next-step autoreset: when step t-1 ended an episode, obs_t is that episode's last observation,
the env ignores a_t and returns the next episode's first observation with reward 0. That
transition is not experience: `valid[t]` is False there, it carries no advantage and takes no
part in any loss, and the GAE chain is cut at the episode's end. Its value V(obs_t) is kept: it
bootstraps a *truncated* episode (time limit), whose last reward is followed by a state with a
future; a *terminated* one (Stop) bootstraps nothing.
"""

from __future__ import annotations

import numpy as np
import torch


class RolloutStorage:
    def __init__(self, steps: int, num_envs: int, obs_specs: dict, hidden_size: int, device):
        t, n = steps, num_envs
        self.steps, self.num_envs, self.device = t, n, device
        self.obs = {
            k: torch.zeros((t, n, *shape), dtype=dtype, device=device)
            for k, (shape, dtype) in obs_specs.items()
        }
        z = dict(device=device)
        self.first = torch.zeros(t, n, dtype=torch.bool, **z)
        self.valid = torch.zeros(t, n, dtype=torch.bool, **z)
        self.on_target = torch.zeros(t, n, dtype=torch.bool, **z)
        self.actions = torch.zeros(t, n, dtype=torch.long, **z)
        self.logprobs = torch.zeros(t, n, **z)
        self.values = torch.zeros(t, n, **z)
        self.rewards = torch.zeros(t, n, **z)
        self.terminated = torch.zeros(t, n, dtype=torch.bool, **z)
        self.truncated = torch.zeros(t, n, dtype=torch.bool, **z)
        self.advantages = torch.zeros(t, n, **z)
        self.returns = torch.zeros(t, n, **z)
        self.h0 = torch.zeros(n, hidden_size, **z)

    def insert_obs(self, t: int, obs: dict, first, valid, on_target) -> None:
        for k, buf in self.obs.items():
            buf[t].copy_(obs[k])
        self.first[t] = first
        self.valid[t] = valid
        self.on_target[t] = on_target

    def insert_step(self, t: int, action, logprob, value, reward, terminated, truncated) -> None:
        self.actions[t] = action
        self.logprobs[t] = logprob
        self.values[t] = value
        self.rewards[t] = reward
        self.terminated[t] = terminated
        self.truncated[t] = truncated

    def compute_returns(self, last_value: torch.Tensor, gamma: float, lam: float) -> None:
        """GAE(gamma, lambda). `last_value`: V of the observation after the last step."""
        gae = torch.zeros(self.num_envs, device=self.device)
        for t in reversed(range(self.steps)):
            next_v = last_value if t == self.steps - 1 else self.values[t + 1]
            not_term = (~self.terminated[t]).float()
            cont = (~(self.terminated[t] | self.truncated[t])).float()
            delta = self.rewards[t] + gamma * next_v * not_term - self.values[t]
            gae = delta + gamma * lam * cont * gae
            self.advantages[t] = gae
        self.advantages *= self.valid.float()
        self.returns = self.advantages + self.values

    def minibatches(self, num_minibatches: int, generator: torch.Generator):
        """Yields recurrent minibatches: whole [T]-step sequences of a subset of the envs."""
        perm = torch.randperm(self.num_envs, generator=generator).to(self.device)
        for idx in torch.tensor_split(perm, min(num_minibatches, self.num_envs)):
            yield {
                "obs": {k: v[:, idx].flatten(0, 1) for k, v in self.obs.items()},
                "first": self.first[:, idx],
                "h0": self.h0[idx],
                "valid": self.valid[:, idx].flatten(),
                "on_target": self.on_target[:, idx].flatten(),
                "actions": self.actions[:, idx].flatten(),
                "logprobs": self.logprobs[:, idx].flatten(),
                "values": self.values[:, idx].flatten(),
                "advantages": self.advantages[:, idx].flatten(),
                "returns": self.returns[:, idx].flatten(),
            }


class PinnedStaging:
    """Moves a step's inputs (a dict of numpy arrays: the observations and the step's flags)
    to the GPU in one pinned, non-blocking copy: every array is packed into one page-locked
    host buffer, laid out once at the first step, and the device tensors returned are views
    of one device buffer (valid until the next call; `RolloutStorage.insert_obs` copies them).
    The copy of step t has finished before step t+1 writes the host buffer (an event waits
    for it), so the buffer is reused without a race."""

    ALIGN = 64

    def __init__(self, device):
        self.device = torch.device(device)
        self.layout = None
        self.event = None

    def _lay_out(self, arrays: dict) -> None:
        layout, off = {}, 0
        for k, a in arrays.items():
            a = np.asarray(a)
            dtype = torch.from_numpy(np.empty(0, dtype=a.dtype)).dtype
            off = -(-off // self.ALIGN) * self.ALIGN
            layout[k] = (off, a.nbytes, tuple(a.shape), dtype)
            off += a.nbytes
        self.layout = layout
        self.host = torch.empty(max(off, 1), dtype=torch.uint8, pin_memory=True)
        self.dev = torch.empty(max(off, 1), dtype=torch.uint8, device=self.device)

        def views(buf):
            return {
                k: buf[o : o + n].view(dt).view(shape) for k, (o, n, shape, dt) in layout.items()
            }

        self.host_views, self.dev_views = views(self.host), views(self.dev)

    def __call__(self, arrays: dict) -> dict:
        if self.layout is None:
            self._lay_out(arrays)
        elif self.event is not None:
            self.event.synchronize()
        for k, v in self.host_views.items():
            a = np.asarray(arrays[k])
            if a.shape != v.shape:
                raise ValueError(f"staging `{k}`: shape {a.shape}, laid out for {tuple(v.shape)}")
            v.copy_(torch.from_numpy(np.ascontiguousarray(a)))
        self.dev.copy_(self.host, non_blocking=True)
        self.event = torch.cuda.Event()
        self.event.record()
        return self.dev_views
