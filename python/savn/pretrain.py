"""`savn pretrain-extractor`: the class-conditional U-Net's dataset, training and report.

Dataset: the Rust batch env renders, in parallel across envs, the mixed binaural spectrogram
(`audio`) and the clean target-only spectrogram (`audio_target`) at the agent's pose, with the
episode's 2-3 sources placed by the core's sampler (distinct classes, every source-source and
receiver-source distance >= env.episode.min_spacing, 1.5 m by default), clips from the
setting's sound split. Receiver poses are the episodes' random starts and random walks from
them (`extractor.decorrelate_steps` random moves between two samples of one env); each env
moves on to a new episode after `EPISODE_SAMPLES` samples. Train examples come from the train
scenes, val from the val scenes. Python touches batches of N examples, never one at a time.

Reported against two baselines on val: "estimate = mixture" (mask 1) and the best single
constant mask c* = <m, t> / <m, m> fitted on train.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import torch

from savn.config import Config, load_config
from savn.fileio import write_json

EPISODE_SAMPLES = 8
COLLECT_ENVS = 32


def collect(cfg: Config, split: str, num: int, seed: int, progress: bool = True) -> dict:
    """`num` (mixture, target, class) examples of `split`, spread evenly over
    `extractor.num_sources`."""
    from tqdm import tqdm

    from savn.envs import make_vector_env

    counts = np.full(len(cfg.extractor.num_sources), num // len(cfg.extractor.num_sources))
    counts[: num - counts.sum()] += 1
    mix, tgt, cls, nsrc = [], [], [], []
    bar = tqdm(total=num, desc=f"extractor data ({split})", unit="ex", disable=not progress)
    k = cfg.extractor.decorrelate_steps + 1
    for n_sources, want in zip(cfg.extractor.num_sources, counts, strict=True):
        d = cfg.to_dict()
        sensors = ["audio", "audio_target"]
        d["env"] = {
            **d["env"],
            "split": split,
            "sensors": sensors,
            "episode": {**d["env"].get("episode", {}), "num_sources": int(n_sources)},
        }
        env = make_vector_env(load_config(d), num_envs=min(COLLECT_ENVS, int(want)))
        rng = np.random.default_rng([seed, int(n_sources), hash(split) % 2**31])
        obs, info = env.reset(seed=seed * 1000 + int(n_sources))
        got, t = 0, 0
        prev_done = np.zeros(env.num_envs, dtype=bool)
        while got < want:
            if t % k == 0:
                take = np.flatnonzero(~prev_done)[: int(want) - got]
                mix.append(obs["audio"][take])
                tgt.append(obs["audio_target"][take])
                cls.append(obs["target_class"][take])
                nsrc.append(np.full(len(take), n_sources))
                got += len(take)
                bar.update(len(take))
            # Random moves; Stop (a new episode next step) after EPISODE_SAMPLES samples.
            actions = rng.integers(1, 4, size=env.num_envs)
            actions[info["step"] >= EPISODE_SAMPLES * k] = 0
            obs, _, term, trunc, info = env.step(actions)
            prev_done = term | trunc
            t += 1
        env.close()
    bar.close()
    return {
        "mixture": np.concatenate(mix),
        "target": np.concatenate(tgt),
        "target_class": np.concatenate(cls).astype(np.int64),
        "num_sources": np.concatenate(nsrc).astype(np.int64),
    }


def _batches(n: int, size: int, gen: torch.Generator | None):
    idx = torch.randperm(n, generator=gen) if gen is not None else torch.arange(n)
    return torch.split(idx, size)


def mse_of(model, data: dict, batch: int = 256) -> float:
    model.eval()
    tot, n = 0.0, 0
    with torch.no_grad():
        for idx in _batches(len(data["mixture"]), batch, None):
            m = torch.from_numpy(data["mixture"][idx.numpy()])
            t = torch.from_numpy(data["target"][idx.numpy()])
            c = torch.from_numpy(data["target_class"][idx.numpy()])
            tot += float(((model.estimate(m, c) - t) ** 2).sum())
            n += t.numel()
    return tot / max(n, 1)


def baselines(train: dict, val: dict) -> dict:
    m, t = train["mixture"].astype(np.float64), train["target"].astype(np.float64)
    c = float((m * t).sum() / max((m * m).sum(), 1e-12))
    vm, vt = val["mixture"].astype(np.float64), val["target"].astype(np.float64)
    return {
        "mixture_mse": float(((vm - vt) ** 2).mean()),
        "constant_mask": c,
        "constant_mask_mse": float(((c * vm - vt) ** 2).mean()),
    }


def pretrain_extractor(cfg: Config, out_dir, device, progress: bool = True) -> dict:
    from tqdm import tqdm

    from savn.allocator import keep_freed_memory
    from savn.envs import sound_inputs
    from savn.models.unet import UNetExtractor, save_extractor

    keep_freed_memory()  # every batch's activations reuse the last one's pages
    e = cfg.extractor
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    torch.manual_seed(e.seed)
    t0 = time.perf_counter()
    train = collect(cfg, "train", e.train_examples, e.seed, progress)
    val = collect(cfg, "val", e.val_examples, e.seed + 1, progress)
    t_data = time.perf_counter() - t0
    base = baselines(train, val)
    bank = sound_inputs(cfg, "train")[0]
    model = UNetExtractor(len(bank.classes), e.base_channels, 3, e.mask_max).to(device)
    opt = torch.optim.Adam(model.parameters(), lr=e.lr)
    gen = torch.Generator().manual_seed(e.seed)
    history = []
    best = float("inf")
    ckpt = out / "extractor.pt"
    tensors = {k: torch.from_numpy(v) for k, v in train.items()}
    n = len(train["mixture"])
    for epoch in range(1, e.epochs + 1):
        model.train()
        tot, cnt = 0.0, 0
        batches = _batches(n, e.batch_size, gen)
        for idx in tqdm(
            batches, desc=f"epoch {epoch}/{e.epochs}", disable=not progress, leave=False
        ):
            m = tensors["mixture"][idx].to(device)
            t = tensors["target"][idx].to(device)
            c = tensors["target_class"][idx].to(device)
            loss = ((model.estimate(m, c) - t) ** 2).mean()
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            tot += float(loss.detach()) * len(idx)
            cnt += len(idx)
        model.cpu()
        v = mse_of(model, val)
        model.to(device)
        history.append({"epoch": epoch, "train_mse": tot / cnt, "val_mse": v})
        print(f"epoch {epoch}: train MSE {tot / cnt:.5f}  val MSE {v:.5f}", flush=True)
        if v < best:
            best = v
            model.cpu()
            save_extractor(
                ckpt,
                model,
                {
                    "val_mse": v,
                    "epoch": epoch,
                    "classes": list(bank.classes),
                    "sounds": {"bank": cfg.sounds.bank, "split": cfg.sounds.split},
                    "baselines": base,
                },
            )
            model.to(device)
    from savn.models.unet import load_extractor

    best_model = load_extractor(ckpt)
    per_sources = {}
    for k in sorted(set(val["num_sources"].tolist())):
        sel = val["num_sources"] == k
        sub = {kk: vv[sel] for kk, vv in val.items()}
        per_sources[str(k)] = {"val_mse": mse_of(best_model, sub), **baselines(train, sub)}
    summary = {
        "checkpoint": str(ckpt),
        "train_examples": n,
        "val_examples": len(val["mixture"]),
        "best_val_mse": best,
        **base,
        "improvement_vs_mixture": 1.0 - best / base["mixture_mse"],
        "improvement_vs_constant_mask": 1.0 - best / base["constant_mask_mse"],
        "by_num_sources": per_sources,
        "data_seconds": t_data,
        "train_seconds": time.perf_counter() - t0 - t_data,
        "history": history,
    }
    write_json(out / "summary.json", summary)
    from savn.viz.extractor import plot_examples

    plot_examples(best_model, val, bank.classes, out / "examples.png")
    return {"summary": summary, "model": best_model}
