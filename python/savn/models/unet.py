"""The class-conditional U-Net target extractor (after Move2Hear's separator).

Input: the mixed binaural spectrogram [B, 2, F, T] (log1p magnitudes) and the target class id,
which enters as one constant channel -> [B, 3, F, T]. The spectrogram is zero-padded at the high
frequency / late time ends to the next multiple of 2^depth (65 x 26 -> 72 x 32 for depth 3) so
every stride-2 level halves it exactly; the output is cropped back. Encoder: Conv k4 s2 p1 -
BatchNorm - LeakyReLU(0.2) per level (no norm on the first, as in pix2pix/Move2Hear); decoder:
ConvTranspose k4 s2 p1 - BatchNorm - ReLU, concatenating the encoder's skip of the same size;
a 1x1 convolution gives the ratio mask, sigmoid-scaled to [0, mask_max]. The estimate of the
target spectrogram is mask (.) mixture.
"""

from __future__ import annotations

import torch
from torch import nn
from torch.nn import functional as F

from savn.models.policy import label_plane


class UNetExtractor(nn.Module):
    def __init__(self, num_classes: int, base: int = 32, depth: int = 3, mask_max: float = 4.0):
        super().__init__()
        self.num_classes = num_classes
        self.base = base
        self.depth = depth
        self.mask_max = float(mask_max)
        chans = [base * 2**i for i in range(depth)]
        self.down = nn.ModuleList()
        cin = 3
        for i, c in enumerate(chans):
            layers: list[nn.Module] = [nn.Conv2d(cin, c, 4, 2, 1)]
            if i > 0:
                layers.append(nn.BatchNorm2d(c))
            layers.append(nn.LeakyReLU(0.2, inplace=True))
            self.down.append(nn.Sequential(*layers))
            cin = c
        self.up = nn.ModuleList()
        for i in reversed(range(depth)):
            cout = chans[i - 1] if i > 0 else base
            cin_up = chans[i] if i == depth - 1 else chans[i] * 2
            self.up.append(
                nn.Sequential(
                    nn.ConvTranspose2d(cin_up, cout, 4, 2, 1),
                    nn.BatchNorm2d(cout),
                    nn.ReLU(inplace=True),
                )
            )
        self.out = nn.Conv2d(base, 2, 1)

    def meta(self) -> dict:
        return {
            "num_classes": self.num_classes,
            "base": self.base,
            "depth": self.depth,
            "mask_max": self.mask_max,
        }

    @classmethod
    def from_meta(cls, meta: dict) -> UNetExtractor:
        """An untrained U-Net of the architecture `meta()` describes."""
        return cls(meta["num_classes"], meta["base"], meta["depth"], meta["mask_max"])

    def mask(self, mixture: torch.Tensor, target_class: torch.Tensor) -> torch.Tensor:
        b, _, f, t = mixture.shape
        m = 2**self.depth
        pf, pt = (-f) % m, (-t) % m
        label = label_plane(target_class, mixture, self.num_classes)
        x = F.pad(torch.cat([mixture, label], dim=1), (0, pt, 0, pf))
        skips = []
        for layer in self.down:
            x = layer(x)
            skips.append(x)
        skips.pop()  # the bottleneck itself
        for i, layer in enumerate(self.up):
            if i > 0:
                x = torch.cat([x, skips.pop()], dim=1)
            x = layer(x)
        mask = torch.sigmoid(self.out(x)) * self.mask_max
        return mask[:, :, :f, :t]

    def estimate(self, mixture: torch.Tensor, target_class: torch.Tensor) -> torch.Tensor:
        """mask (.) mixture: the estimated target spectrogram, shaped like `mixture`."""
        return self.mask(mixture, target_class) * mixture

    def forward(self, mixture, target_class):
        return self.estimate(mixture, target_class)


def save_extractor(path, model: UNetExtractor, extra: dict) -> None:
    from savn.rl.checkpoint import save_atomic

    save_atomic(
        path, {"kind": "savn-extractor", "meta": model.meta(), "state": model.state_dict(), **extra}
    )


def load_extractor(path, num_classes: int | None = None) -> UNetExtractor:
    """A pre-trained extractor from `savn pretrain-extractor`; checks its shape and class count."""
    from savn import ConfigError
    from savn.rl.checkpoint import load_checkpoint

    ck = load_checkpoint(path)
    if ck.get("kind") != "savn-extractor":
        raise ConfigError(
            f"extractor checkpoint {path}: not an extractor (kind {ck.get('kind')!r}); "
            "make one with `savn pretrain-extractor`"
        )
    meta = ck["meta"]
    if num_classes is not None and meta["num_classes"] != num_classes:
        raise ConfigError(
            f"extractor checkpoint {path}: trained for {meta['num_classes']} classes, "
            f"the sound bank has {num_classes}"
        )
    model = UNetExtractor.from_meta(meta)
    try:
        model.load_state_dict(ck["state"])
    except RuntimeError as e:
        raise ConfigError(
            f"extractor checkpoint {path}: weights do not fit the U-Net: {e}"
        ) from None
    model.eval()
    return model
