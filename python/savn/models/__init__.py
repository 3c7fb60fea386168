"""Agents: the recurrent AV-Nav policy family (`policy.py`), the U-Net extractor (`unet.py`)
and the perfect-stopping baselines (`baselines.py`).

| name | what | privileged at evaluation |
|---|---|---|
| avnav-label | AV-Nav + the target class as a spectrogram channel (report's Chen & Jain) | no |
| disentangler | GRU of 10 x 64 class blocks, absent-class blocks regularised to 0 | no |
| disentangler-audio | the same regulariser on the audio encoder's output (report's fix) | no |
| extractor | frozen pre-trained U-Net estimate -> audio encoder | no |
| oracle-audio | avnav-label on the clean target spectrogram (extraction ceiling) | yes |
| random-perfect-stop | random moves, Stop on the target | yes |
| forward-perfect-stop | MoveForward, Stop on the target | yes |
"""

from __future__ import annotations

from savn.models.baselines import ForwardPerfectStop, RandomPerfectStop
from savn.models.policy import (
    AVNavLabel,
    Disentangler,
    DisentanglerAudio,
    ExtractorAgent,
    OracleAudio,
    RecurrentPolicy,
)

LEARNED = {
    cls.name: cls
    for cls in (AVNavLabel, Disentangler, DisentanglerAudio, ExtractorAgent, OracleAudio)
}
BASELINES = {cls.name: cls for cls in (RandomPerfectStop, ForwardPerfectStop)}
AGENTS = [*LEARNED, *BASELINES]

__all__ = ["AGENTS", "BASELINES", "LEARNED", "RecurrentPolicy", "build_agent", "check_agent"]


def check_agent(name: str) -> None:
    from savn import ConfigError

    if name not in LEARNED and name not in BASELINES:
        raise ConfigError(
            f"config `model.agent`: unknown agent {name!r}; expected one of: {', '.join(AGENTS)}"
        )


def required_sensors(name: str, model_cfg) -> list[str]:
    """The env sensors an agent reads."""
    check_agent(name)
    if name in BASELINES:
        return []
    audio = LEARNED[name].audio_key
    goal = ["pose"] if getattr(model_cfg, "goal_coef", 0.0) > 0 else []
    return [*model_cfg.visual, audio, *goal]


def build_agent(
    name: str,
    model_cfg,
    obs_shapes: dict | None = None,
    num_classes: int = 10,
    seed: int = 0,
    extractor=None,
):
    """An agent by name. Learned agents need the env's observation shapes (`obs_shapes`:
    sensor -> shape of one env's array); `extractor` is the U-Net for the extractor agent
    (loaded from `model.extractor_checkpoint` when not given)."""
    from savn import ConfigError

    check_agent(name)
    if name in BASELINES:
        return BASELINES[name](seed)
    cls = LEARNED[name]
    import torch

    # Initial weights on one thread: orthogonal init runs a QR whose last bits depend on
    # torch's thread count, so a seed gives the same weights on any machine and in any process
    # (a trainer built first in a process used every core, later ones the count set before).
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        if cls is ExtractorAgent:
            if extractor is None:
                if not model_cfg.extractor_checkpoint:
                    raise ConfigError(
                        "config `model.extractor_checkpoint`: the extractor agent needs a "
                        "pre-trained U-Net; run `savn pretrain-extractor` and set its path"
                    )
                from savn.models.unet import load_extractor

                extractor = load_extractor(model_cfg.extractor_checkpoint, num_classes)
            return cls(model_cfg, obs_shapes, num_classes, extractor)
        return cls(model_cfg, obs_shapes, num_classes)
    except ValueError as e:
        if isinstance(e, ConfigError):
            raise
        raise ConfigError(str(e)) from None
    finally:
        torch.set_num_threads(threads)
