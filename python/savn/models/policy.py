"""The recurrent actor-critic shared by every learned agent, and its per-agent variations.

`RecurrentPolicy` = visual CNN (optional) + audio CNN -> concatenation -> 1-layer GRU ->
actor Linear(-> 4, orthogonal gain 0.01) and critic Linear(-> 1). Agents differ only in
four small hooks: what the audio encoder sees (`audio_input`), what of the audio features the
GRU sees (`audio_features`), what of the GRU output the heads see (`head_input`) and an extra
loss (`aux_losses`). The PPO (`savn.rl.ppo`) is the same for all of them.

Tensors: observations arrive as the env returns them, flattened over (time, env):
`rgb` uint8 [B, H, W, 3], `depth` float32 [B, H, W, 1], `audio` float32 [B, 2, F, T],
`target_class` int64 [B]; `classes_present` float32 [B, num_classes] rides along for the
disentanglers' regulariser.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import torch
from torch import nn
from torch.nn import functional as F

from savn.models.encoders import AudioCNN, VisualCNN
from savn.models.gru import masked_gru

NUM_ACTIONS = 4


@dataclass
class PolicyOutput:
    logits: torch.Tensor  # [B, 4] log-probabilities of the actions (B = T * N in an update)
    value: torch.Tensor  # [B]
    hidden: torch.Tensor  # [N, H]: the GRU state after the last step
    # Intermediate tensors some agents regularise (GRU outputs, audio features), [B, ...].
    extras: dict[str, torch.Tensor] = field(default_factory=dict)
    # The same log-probabilities as PPO may train them: with the supervised Stop head, the
    # Stop logit enters detached (only the stop loss moves it).
    ppo_logits: torch.Tensor | None = None
    # The supervised Stop head's logit s (P(Stop) = sigmoid(s)); None for the softmax head.
    stop_logit: torch.Tensor | None = None


GOAL_DIM = 3


def goal_vector(pose: torch.Tensor, target_xy: torch.Tensor) -> torch.Tensor:
    """The auxiliary goal target: (cos, sin) of the target's bearing from the agent's facing
    direction (positive to the left) and log(1 + distance in metres). `pose` [B, >=3] is the
    `pose` sensor (x, y, heading; heading 0 faces +y, turning left adds pi/2), `target_xy`
    [B, 2] the target source's position."""
    d = target_xy.to(pose.dtype) - pose[:, :2]
    th = pose[:, 2]
    fwd = -torch.sin(th) * d[:, 0] + torch.cos(th) * d[:, 1]
    left = -torch.cos(th) * d[:, 0] - torch.sin(th) * d[:, 1]
    dist = torch.sqrt(fwd * fwd + left * left)
    safe = dist.clamp(min=1e-6)
    cos = torch.where(dist > 1e-6, fwd / safe, torch.ones_like(dist))
    sin = torch.where(dist > 1e-6, left / safe, torch.zeros_like(dist))
    return torch.stack([cos, sin, torch.log1p(dist)], dim=1)


def label_plane(target_class: torch.Tensor, like: torch.Tensor, num_classes: int) -> torch.Tensor:
    """The target class as one constant channel shaped like `like`'s first channel, with the
    value (id + 1) / num_classes in (0, 1]: the scale of the log1p spectrogram it rides with.
    (The raw id, up to 9 beside spectrogram values of mean 0.3, gave every audio feature a
    class-dependent offset 15x its audio-driven variation at initialisation.)"""
    b, _, h, w = like.shape
    value = (target_class.to(like.dtype) + 1.0) / float(num_classes)
    return value.view(b, 1, 1, 1).expand(b, 1, h, w)


def absent_mask(classes_present: torch.Tensor, block: int) -> torch.Tensor:
    """b of the report's Eq. 1: 1 on the `block`-wide feature blocks of classes absent from the
    mixture, 0 on those present. [B, C] -> [B, C * block]."""
    return (1.0 - classes_present).repeat_interleave(block, dim=1)


def block_penalty(features: torch.Tensor, classes_present: torch.Tensor, block: int):
    """Per-sample ||features (.) b||^2 (Eq. 1 without alpha), [B]."""
    return (features * absent_mask(classes_present, block)).pow(2).sum(dim=1)


def target_block(features: torch.Tensor, target: torch.Tensor, block: int) -> torch.Tensor:
    """The `block` features of the target class: [B, C * block] -> [B, block]."""
    b = features.shape[0]
    return features.view(b, -1, block)[torch.arange(b, device=features.device), target]


class RecurrentPolicy(nn.Module):
    """The AV-Nav actor-critic; subclasses set `name` and override the hooks."""

    name = "recurrent"
    learned = True
    # Reads privileged (ground-truth) inputs at evaluation; marked in every output.
    privileged = False
    audio_key = "audio"
    audio_channels = 2
    # Entries a frozen part of the agent derives from the observation: name -> the observation
    # entry whose shape it has. `precompute` fills them once per rollout step and storage keeps
    # them, so the PPO epochs do not run the frozen part again on every minibatch.
    derived: dict[str, str] = {}

    def __init__(self, model_cfg, obs_shapes: dict[str, tuple], num_classes: int):
        super().__init__()
        self.cfg = model_cfg
        self.num_classes = num_classes
        self.visual_keys = list(model_cfg.visual)
        if self.audio_key not in obs_shapes:
            raise ValueError(
                f"agent {self.name}: needs the `{self.audio_key}` sensor in env.sensors"
            )
        for k in self.visual_keys:
            if k not in obs_shapes:
                raise ValueError(
                    f"agent {self.name}: model.visual lists `{k}`, which is not in env.sensors"
                )
        audio_hw = tuple(obs_shapes[self.audio_key][-2:])
        self.visual = None
        vis_dim = 0
        if self.visual_keys:
            hw = tuple(obs_shapes[self.visual_keys[0]][:2])
            ch = sum(obs_shapes[k][-1] for k in self.visual_keys)
            self.visual = VisualCNN(ch, hw, 512)
            vis_dim = 512
        self.audio = AudioCNN(self.audio_channels, audio_hw, self.audio_out_dim())
        self.hidden_size = self.gru_hidden_size()
        self.gru = nn.GRU(vis_dim + self.gru_audio_dim(), self.hidden_size)
        for name, p in self.gru.named_parameters():
            if "weight" in name:
                nn.init.orthogonal_(p)
            else:
                nn.init.zeros_(p)
        head = self.head_dim()
        self.actor = nn.Linear(head, NUM_ACTIONS)
        nn.init.orthogonal_(self.actor.weight, gain=0.01)
        nn.init.zeros_(self.actor.bias)
        self.supervised_stop = getattr(model_cfg, "stop_head", "softmax") == "supervised"
        if self.supervised_stop:
            # P(Stop) starts at 1/4, as with a uniform 4-way softmax.
            with torch.no_grad():
                self.actor.bias[0] = -math.log(3.0)
        self.critic = nn.Linear(head, 1)
        nn.init.orthogonal_(self.critic.weight)
        nn.init.zeros_(self.critic.bias)
        self.goal_coef = float(getattr(model_cfg, "goal_coef", 0.0))
        self.goal_head = nn.Linear(head, GOAL_DIM) if self.goal_coef > 0 else None

    # --- sizes (overridden by agents) ---
    def audio_out_dim(self) -> int:
        return 512

    def gru_audio_dim(self) -> int:
        return self.audio_out_dim()

    def gru_hidden_size(self) -> int:
        return self.cfg.hidden_size

    def head_dim(self) -> int:
        return self.hidden_size

    # --- hooks ---
    def audio_input(self, obs: dict[str, torch.Tensor]) -> torch.Tensor:
        return obs[self.audio_key]

    def audio_features(self, a: torch.Tensor, obs: dict[str, torch.Tensor], extras: dict):
        return a

    def head_input(self, h: torch.Tensor, obs: dict[str, torch.Tensor], extras: dict):
        return h

    def precompute(self, obs: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        """The `derived` entries for one step's observations (none by default)."""
        return {}

    def aux_losses(self, out: PolicyOutput, obs: dict, valid: torch.Tensor) -> dict:
        """Extra loss terms (name -> scalar), averaged over `valid` samples."""
        return {}

    # --- the network ---
    def obs_keys(self) -> list[str]:
        """Observation entries this agent reads (kept in rollout storage)."""
        return [*self.visual_keys, self.audio_key, "target_class", "classes_present"]

    def train_keys(self) -> list[str]:
        """Entries kept in rollout storage: `obs_keys`, the `derived` entries and the
        privileged training targets."""
        goal = ["goal"] if self.goal_head is not None else []
        return [*self.obs_keys(), *self.derived, *goal]

    def goal_loss(self, out: PolicyOutput, goal: torch.Tensor) -> torch.Tensor:
        """Per-sample MSE of the auxiliary goal head against `goal` [B, 3] (`goal_vector`)."""
        return (self.goal_head(out.extras["head"]).float() - goal).pow(2).sum(dim=1)

    def initial_state(self, num_envs: int, device) -> torch.Tensor:
        return torch.zeros(num_envs, self.hidden_size, device=device)

    def encode(self, obs: dict[str, torch.Tensor]) -> tuple[torch.Tensor, dict]:
        extras: dict[str, torch.Tensor] = {}
        parts = []
        if self.visual is not None:
            planes = []
            for k in self.visual_keys:
                x = obs[k]
                x = x.float() / 255.0 if x.dtype == torch.uint8 else x.float()
                planes.append(x.permute(0, 3, 1, 2))
            parts.append(self.visual(torch.cat(planes, dim=1)).float())
        a = self.audio(self.audio_input(obs)).float()
        parts.append(self.audio_features(a, obs, extras))
        return torch.cat(parts, dim=1), extras

    def _gru(self, x: torch.Tensor, h0: torch.Tensor, first: torch.Tensor):
        """GRU over [T, N, F] with the state zeroed where `first` [T, N] is set
        (`savn.models.gru`: one input projection for all steps, no call per episode)."""
        return masked_gru(self.gru, x, h0, first)

    def forward(self, obs: dict[str, torch.Tensor], h0: torch.Tensor, first: torch.Tensor):
        """`obs` flattened over [T * N], `h0` [N, H], `first` bool [T, N] -> PolicyOutput."""
        t_len, n = first.shape
        device_type = h0.device.type
        with torch.autocast(device_type, dtype=torch.bfloat16, enabled=device_type == "cuda"):
            x, extras = self.encode(obs)
        x = x.float().view(t_len, n, -1)
        out, h = self._gru(x, h0, first)
        out = out.reshape(t_len * n, -1)
        extras["gru"] = out
        z = self.head_input(out, obs, extras)
        extras["head"] = z
        raw = self.actor(z).float()
        value = self.critic(z).squeeze(-1)
        if not self.supervised_stop:
            logp = F.log_softmax(raw, dim=-1)
            return PolicyOutput(logp, value, h, extras, ppo_logits=logp)
        s, moves = raw[:, 0], F.log_softmax(raw[:, 1:], dim=-1)

        def joint(stop):
            return torch.cat([F.logsigmoid(stop)[:, None], F.logsigmoid(-stop)[:, None] + moves], 1)

        return PolicyOutput(joint(s), value, h, extras, ppo_logits=joint(s.detach()), stop_logit=s)


class AVNavLabel(RecurrentPolicy):
    """Modified Chen & Jain et al.: the target class id as an extra constant spectrogram
    channel (3 channels in)."""

    name = "avnav-label"
    audio_channels = 3

    def audio_input(self, obs):
        a = obs[self.audio_key]
        return torch.cat([a, label_plane(obs["target_class"], a, self.num_classes)], dim=1)


class OracleAudio(AVNavLabel):
    """avnav-label fed the clean target-only spectrogram (`audio_target`): the ceiling that
    perfect extraction would reach. Privileged: it hears what no deployed agent can."""

    name = "oracle-audio"
    privileged = True
    audio_key = "audio_target"


class Disentangler(RecurrentPolicy):
    """Class-conditional latent disentangler: GRU output of `class_block` features per class
    (10 x 64 = 640); loss + alpha ||h (.) b||^2 with b = 1 on the blocks of absent classes;
    only the target class's block feeds the actor and the critic. The audio encoder sees the
    mixture (the target enters through the block selection)."""

    name = "disentangler"

    def gru_hidden_size(self) -> int:
        return self.num_classes * self.cfg.class_block

    def head_dim(self) -> int:
        return self.cfg.class_block

    def head_input(self, h, obs, extras):
        return target_block(h, obs["target_class"], self.cfg.class_block)

    def reg_features(self, out: PolicyOutput) -> torch.Tensor:
        return out.extras["gru"]

    def aux_losses(self, out, obs, valid):
        pen = block_penalty(self.reg_features(out), obs["classes_present"], self.cfg.class_block)
        w = valid.to(pen.dtype)
        return {"disentangle": self.cfg.alpha * (pen * w).sum() / w.sum().clamp(min=1.0)}


class DisentanglerAudio(Disentangler):
    """The report's proposed fix (Sec. V-F): the same regulariser on the audio encoder's output
    (10 x 64 class blocks); the GRU sees the visual features and the target class's audio
    block; GRU and heads are the baseline's (512)."""

    name = "disentangler-audio"

    def audio_out_dim(self) -> int:
        return self.num_classes * self.cfg.class_block

    def gru_audio_dim(self) -> int:
        return self.cfg.class_block

    def gru_hidden_size(self) -> int:
        return self.cfg.hidden_size

    def head_dim(self) -> int:
        return self.hidden_size

    def audio_features(self, a, obs, extras):
        extras["audio"] = a
        return target_block(a, obs["target_class"], self.cfg.class_block)

    def head_input(self, h, obs, extras):
        return h

    def reg_features(self, out):
        return out.extras["audio"]


class ExtractorAgent(RecurrentPolicy):
    """Class-conditional target extraction: a frozen, pre-trained U-Net estimates the target's
    spectrogram (mask (.) mixture) from the mixture and the class label; the estimate feeds the
    audio encoder (2 channels)."""

    name = "extractor"
    derived = {"audio_est": "audio"}

    def __init__(self, model_cfg, obs_shapes, num_classes, extractor: nn.Module):
        super().__init__(model_cfg, obs_shapes, num_classes)
        self.extractor = extractor
        for p in self.extractor.parameters():
            p.requires_grad_(False)
        self.extractor.eval()

    def train(self, mode: bool = True):
        super().train(mode)
        self.extractor.eval()  # frozen: batch-norm statistics stay those of pre-training
        return self

    def audio_input(self, obs):
        if "audio_est" in obs:  # computed at rollout time (`precompute`)
            return obs["audio_est"]
        return self.estimate(obs)

    def precompute(self, obs):
        return {"audio_est": self.estimate(obs)}

    def estimate(self, obs) -> torch.Tensor:
        """The extracted target spectrogram the policy hears (also for pictures and videos)."""
        with torch.no_grad():
            return self.extractor.estimate(obs[self.audio_key], obs["target_class"]).float()


def stop_loss(out: PolicyOutput, on_target: torch.Tensor) -> torch.Tensor:
    """Per-sample stop loss: BCE between P(Stop) and the privileged `on_target` flag."""
    if out.stop_logit is not None:
        return F.binary_cross_entropy_with_logits(
            out.stop_logit.float(), on_target.float(), reduction="none"
        )
    return stop_bce(out.logits, on_target)


def stop_bce(logits: torch.Tensor, on_target: torch.Tensor) -> torch.Tensor:
    """Per-sample binary cross-entropy between a 4-way softmax's P(Stop) and `on_target`."""
    logp = F.log_softmax(logits.float(), dim=-1)
    log_stop = logp[:, 0]
    log_go = torch.logsumexp(logp[:, 1:], dim=-1)
    y = on_target.float()
    return -(y * log_stop + (1.0 - y) * log_go)
