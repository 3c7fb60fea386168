"""One episode as the agent lived it: a GIF (and a PNG contact sheet) of, per step, the
egocentric RGB and depth, the map with the path so far, the mixed binaural spectrogram (and,
for the extractor agent, the U-Net's estimate of the target that the policy hears), the action
taken and the policy's probabilities; and the binaural WAV of what it heard, 1 s per step as
the simulator rendered it (all steps normalised by one common peak, so loudness changes stay).
"""

from __future__ import annotations

import gzip
import json
import tempfile
from pathlib import Path

import numpy as np

ACTION_NAMES = ("Stop", "Forward", "Left", "Right")
FRAME_SIZE = (12.0, 6.5)  # inches
FRAME_DPI = 80
SHEET_FRAMES = 8


def single_episode_env(cfg, split: str, dataset_path, index: int):
    """A one-env batch that plays the episode `index` (its id or its index) of a dataset
    (written alone to a temporary dataset file)."""
    from savn.config import load_config
    from savn.envs import make_vector_env
    from savn.episodes import find
    from savn.trajectories import load_dataset

    ds = load_dataset(dataset_path)
    eps = [find(ds["episodes"], index, "--episode", dataset_path)[1]]  # an id or an index
    tmp = Path(tempfile.mkdtemp(prefix="savn-episode-")) / "episode.json.gz"
    with gzip.open(tmp, "wt") as f:
        json.dump({**ds, "episodes": eps}, f)
    d = cfg.to_dict()
    d["env"] = {**d["env"], "split": split, "episode_order": "sequential"}
    return make_vector_env(load_config(d), num_envs=1, episodes=str(tmp)), eps[0]


def play(agent, env, device, max_steps: int, greedy: bool, seed: int = 0) -> list[dict]:
    import torch

    from savn.evaluate import AgentRunner, obs_to_torch

    runner = AgentRunner(agent, 1, device, seed)
    agent.eval()
    obs, info = env.reset(seed=seed)
    steps = []
    for _ in range(max_steps):
        a = runner.act(obs, info, greedy)
        probs = torch.softmax(runner.last.logits.float(), -1)[0].cpu().numpy()
        est = None
        if hasattr(agent, "estimate"):
            with torch.no_grad():
                x = obs_to_torch(obs, info, agent.obs_keys(), torch.device(device))
                est = agent.estimate(x)[0].float().cpu().numpy()
        steps.append(
            {
                "rgb": obs["rgb"][0].copy(),
                "depth": obs["depth"][0, ..., 0].copy(),
                "audio": obs["audio"][0].copy(),
                "estimate": est,
                "waveform": obs["waveform"][0].copy(),
                "xy": obs["pose"][0, :2].copy(),
                "heading": float(obs["pose"][0, 2]),
                "action": int(a[0]),
                "probs": probs,
            }
        )
        obs, _, term, trunc, info = env.step(a)
        if term[0] or trunc[0]:
            result = {k: float(info[k][0]) for k in ("success", "spl", "sna")}
            steps[-1]["result"] = result
            steps.append(
                {
                    "xy": obs["pose"][0, :2].copy(),
                    "heading": float(obs["pose"][0, 2]),
                    "final": True,
                    "result": result,
                }
            )
            break
    return steps


def spectrogram_pair(spec: np.ndarray) -> np.ndarray:
    """[2, F, T] -> [F, 2T + 1]: left ear | right ear."""
    gap = np.full((spec.shape[1], 1), np.nan, dtype=np.float32)
    return np.concatenate([spec[0], gap, spec[1]], axis=1)


def draw_frames(scene, episode, classes, steps, extractor: bool, title: str) -> list[np.ndarray]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from savn.viz.scene import plot_scene

    fig = plt.figure(figsize=FRAME_SIZE, dpi=FRAME_DPI)
    ax_rgb = fig.add_axes([0.01, 0.52, 0.2, 0.4])
    ax_dep = fig.add_axes([0.01, 0.06, 0.2, 0.4])
    ax_map = fig.add_axes([0.24, 0.08, 0.36, 0.84])
    ax_mix = fig.add_axes([0.64, 0.62, 0.34, 0.28])
    ax_est = fig.add_axes([0.64, 0.33, 0.34, 0.2])
    ax_pr = fig.add_axes([0.67, 0.06, 0.3, 0.18])
    plot_scene(scene, episode, classes, ax=ax_map, show_nodes=False)
    ax_map.get_legend().remove()
    live = [s for s in steps if not s.get("final")]
    first = live[0]
    im_rgb = ax_rgb.imshow(first["rgb"])
    dmax = max(float(s["depth"].max()) for s in live) or 1.0
    im_dep = ax_dep.imshow(first["depth"], cmap="viridis", vmin=0.0, vmax=dmax)
    for a, t in ((ax_rgb, "RGB"), (ax_dep, "depth")):
        a.set_title(t, fontsize=8)
        a.set_axis_off()
    vmax = max(float(s["audio"].max()) for s in live) or 1.0
    im_mix = ax_mix.imshow(
        spectrogram_pair(first["audio"]), origin="lower", aspect="auto", vmin=0, vmax=vmax
    )
    ax_mix.set_title("mixture heard (left | right ear)", fontsize=8)
    ax_mix.set_axis_off()
    im_est = None
    if extractor:
        emax = max(float(s["estimate"].max()) for s in live) or 1.0
        im_est = ax_est.imshow(
            spectrogram_pair(first["estimate"]), origin="lower", aspect="auto", vmin=0, vmax=emax
        )
        ax_est.set_title("extracted target (U-Net estimate)", fontsize=8)
    else:
        ax_est.text(0.5, 0.5, "(no extractor)", ha="center", va="center", fontsize=8)
    ax_est.set_axis_off()
    bars = ax_pr.bar(ACTION_NAMES, first["probs"], color="#888")
    ax_pr.set_ylim(0, 1)
    ax_pr.set_ylabel("P(action)", fontsize=7)
    ax_pr.tick_params(labelsize=7)
    (path_line,) = ax_map.plot([], [], "-", color="k", lw=2.0, zorder=9)
    agent_dot = None
    head = fig.suptitle("", fontsize=9)
    frames = []
    xy = np.array([s["xy"] for s in steps])
    heading = np.array([s["heading"] for s in steps])
    for t, s in enumerate(steps):
        src = s if not s.get("final") else live[-1]
        im_rgb.set_data(src["rgb"])
        im_dep.set_data(src["depth"])
        im_mix.set_data(spectrogram_pair(src["audio"]))
        if im_est is not None:
            im_est.set_data(spectrogram_pair(src["estimate"]))
        for b, p in zip(bars, src["probs"], strict=True):
            b.set_height(float(p))
            b.set_color("#888")
        path_line.set_data(xy[: t + 1, 0], xy[: t + 1, 1])
        if agent_dot is not None:
            agent_dot.remove()
        # The agent: a white triangle pointing where it faces (heading 0 = +y, left = +90°).
        agent_dot = ax_map.scatter(
            xy[t : t + 1, 0],
            xy[t : t + 1, 1],
            s=160,
            marker=(3, 0, float(np.degrees(heading[t]))),
            color="white",
            edgecolor="k",
            lw=1.5,
            zorder=10,
        )
        if s.get("final"):
            r = s["result"]
            what = f"end: success {r['success']:.0f}, SPL {r['spl']:.2f}, SNA {r['sna']:.2f}"
        else:
            bars[s["action"]].set_color("C3")
            what = f"step {t + 1}: {ACTION_NAMES[s['action']]}"
        head.set_text(f"{title} — {what}")
        fig.canvas.draw()
        frames.append(np.asarray(fig.canvas.buffer_rgba())[..., :3].copy())
    plt.close(fig)
    return frames


def contact_sheet(frames: list[np.ndarray], n: int = SHEET_FRAMES) -> np.ndarray:
    idx = np.unique(np.linspace(0, len(frames) - 1, min(n, len(frames))).round().astype(int))
    tiles = [frames[i] for i in idx]
    cols = 2
    rows = -(-len(tiles) // cols)
    h, w, _ = tiles[0].shape
    sheet = np.full((rows * h, cols * w, 3), 255, dtype=np.uint8)
    for k, im in enumerate(tiles):
        r, c = divmod(k, cols)
        sheet[r * h : (r + 1) * h, c * w : (c + 1) * w] = im
    return sheet


def render_episode(
    checkpoint,
    out,
    *,
    episode: int = 0,
    episodes: int | None = None,
    split: str = "test",
    max_steps: int = 100,
    greedy: bool = False,
    config=None,
    overrides=(),
    device="auto",
    seed: int = 0,
    gif: bool = True,
) -> dict:
    import soundfile as sf

    from savn.config import load_config
    from savn.evaluate import eval_dataset
    from savn.sounds import CLASSES
    from savn.train import agent_from_checkpoint, resolve_device
    from savn.trajectories import scenes_by_id

    dev = resolve_device(device)
    agent, run_cfg = agent_from_checkpoint(checkpoint, dev)
    cfg = load_config(config if config else run_cfg, list(overrides))
    sensors = list(run_cfg.env.get("sensors") or [])
    for s in ("rgb", "depth", "audio", "waveform", "pose"):
        if s not in sensors:
            sensors.append(s)
    cfg.env["sensors"] = sensors
    n = episodes if episodes is not None else cfg.eval.episodes
    ds = eval_dataset(cfg, split, n, cfg.eval.seed, Path(cfg.run_dir) / "episodes")
    env, ep = single_episode_env(cfg, split, ds, episode)
    steps = play(agent, env, dev, max_steps, greedy, seed)
    env.close()
    scene = scenes_by_id(cfg.env, split)[ep["scene_id"]]
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    title = f"{agent.name}, episode {ep['episode_id']} ({scene.id})"
    frames = draw_frames(scene, ep, CLASSES, steps, agent.name == "extractor", title)
    files = []
    import matplotlib.pyplot as plt

    p = out.with_suffix(".png")
    tmp = p.with_name(f".{p.name}.tmp.png")
    plt.imsave(tmp, contact_sheet(frames))
    tmp.replace(p)
    files.append(str(p))
    if gif:
        try:
            import imageio.v3 as iio
        except ImportError:
            import sys

            print(
                "savn: warning: no GIF (it needs imageio: pip install 'savn[viz]'); the PNG "
                "contact sheet and the WAV are written",
                file=sys.stderr,
            )
        else:
            p = out.with_suffix(".gif")
            tmp = p.with_name(f".{p.name}.tmp.gif")
            iio.imwrite(tmp, np.stack(frames), duration=500, loop=0)
            tmp.replace(p)
            files.append(str(p))
    wave = np.concatenate([s["waveform"] for s in steps if not s.get("final")], axis=1)
    peak = float(np.abs(wave).max()) or 1.0
    p = out.with_suffix(".wav")
    tmp = p.with_name(f".{p.name}.tmp.wav")
    sf.write(tmp, (0.99 * wave / peak).T.astype(np.float32), 16000, subtype="PCM_16", format="WAV")
    tmp.replace(p)
    files.append(str(p))
    live = [s for s in steps if not s.get("final")]
    res = steps[-1].get("result", {"success": 0.0, "spl": 0.0, "sna": 0.0})
    return {
        "episode_id": ep["episode_id"],
        "steps": len(live),
        "success": res["success"],
        "frames": len(frames),
        "frame_shape": list(frames[0].shape),
        "wav_seconds": wave.shape[1] / 16000,
        "files": files,
    }
