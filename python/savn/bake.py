"""Baked traces: `savn acoustics bake` traces every node of a scene set as a source ahead of
time and writes, per scene, the late-energy histograms the engine would compute
(`crates/savn-sim/src/acoustics/bake.rs`). An env whose `env.audio.bake_dir` holds a bake for
its scenes and settings memory-maps it and skips the trace of every source on a node: a source
the process has never heard then costs its image sources and edge paths only.

`env.audio.bake_dir` is `auto` by default: `$SAVN_BAKE_DIR`, else `$XDG_CACHE_HOME/savn/bake`,
else `~/.cache/savn/bake`; a path names a folder; `null` never reads a bake. Files are keyed by
a hash of everything a trace depends on (the engine's source, the scene, the receivers, the
audio settings, the sources' height), so a bake is found only by the settings that made it and
holds bit for bit what the tracer computes; stale ones are simply never found (delete the folder
to reclaim the space).
"""

from __future__ import annotations

import json
import os
import re
import time
from dataclasses import dataclass
from pathlib import Path

AUTO = "auto"


def default_dir() -> Path:
    """Where `auto` looks: `$SAVN_BAKE_DIR`, `$XDG_CACHE_HOME/savn/bake` or `~/.cache/savn/bake`."""
    if os.environ.get("SAVN_BAKE_DIR"):
        return Path(os.environ["SAVN_BAKE_DIR"])
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "savn" / "bake"


def resolve_dir(value) -> Path | None:
    """`env.audio.bake_dir` as a folder (None: no bake is read)."""
    if value is None:
        return None
    if value == AUTO:
        return default_dir()
    return Path(value).expanduser()


def resolve_env(env: dict) -> dict:
    """`env` (the config's own keys; the core fills in the rest) with `audio.bake_dir`
    resolved to a path or null: absent means `auto`. Returns a copy."""
    audio = env.get("audio")
    if audio is not None and not isinstance(audio, dict):
        return env  # the core names the field
    audio = dict(audio or {})
    value = audio.get("bake_dir", AUTO)
    if value is not None and not isinstance(value, str):
        return env
    d = resolve_dir(value)
    audio["bake_dir"] = None if d is None else str(d)
    return {**env, "audio": audio}


AUDIO_SENSORS = ("audio", "audio_target", "waveform")


def _setup(cfg):
    """(audio JSON without bake_dir, source height, resolved bake folder or None)."""
    from savn.config import env_value

    env = json.loads(cfg.env_json())
    audio = env["audio"]
    height = float(env_value(cfg, "episode.source_height"))
    return json.dumps({**audio, "bake_dir": None}), height, audio.get("bake_dir")


def missing(cfg, scenes=None, split: str = "train") -> tuple[int, int]:
    """(scenes without a bake for `cfg`'s settings, scenes): of `scenes` (an env's, so none are
    generated again) or else of `split`; (0, 0) when the env hears nothing or reads no bake."""
    from savn import _sim
    from savn.config import env_value

    audio_json, height, d = _setup(cfg)
    if d is None or not set(env_value(cfg, "sensors")) & set(AUDIO_SENSORS):
        return 0, 0
    if scenes is None:
        scenes = _sim.scene_set(cfg.env_json(), split)
    gone = sum(not _sim.bake_path(s, audio_json, height, d)[1] for s in scenes)
    return gone, len(scenes)


@dataclass
class SceneBake:
    scene: str
    path: str
    sources: int
    bytes: int
    seconds: float
    existed: bool


def bake(cfg, splits=("train",), out: str | Path | None = None, progress: bool = True, chunk=8):
    """Bakes the scenes of `splits` of config `cfg` into `out` (default: the config's
    `env.audio.bake_dir`); returns one `SceneBake` per scene. Scenes already baked for these
    settings are skipped. Ctrl-C stops between (or inside) traces and leaves no partial file."""
    from tqdm import tqdm

    from savn import _sim
    from savn.config import ConfigError

    audio_json, height, bake_dir = _setup(cfg)
    if out is None:
        out = bake_dir
        if out is None:
            raise ConfigError(
                "config `env.audio.bake_dir`: null (no bake is read); give --dir or set a folder"
            )
    out = Path(out)
    results: list[SceneBake] = []
    for split in splits:
        scenes = _sim.scene_set(cfg.env_json(), split)
        total = sum(s.num_nodes for s in scenes)
        bar = tqdm(total=total, desc=f"bake {split}", unit="src", disable=not progress)
        try:
            for s in scenes:
                t0 = time.perf_counter()
                # One writer (one temporary file) at a time.
                w = _sim.BakeWriter(s, audio_json, height, str(out))
                try:
                    existed = w.existed
                    if existed:
                        bar.update(s.num_nodes)
                    while (n := w.step(chunk)) > 0:
                        bar.update(n)
                    size = w.file_bytes
                    path = w.finish()
                finally:
                    w.close()
                results.append(
                    SceneBake(
                        scene=s.id,
                        path=str(path),
                        sources=s.num_nodes,
                        bytes=int(size),
                        seconds=time.perf_counter() - t0,
                        existed=bool(existed),
                    )
                )
        finally:
            bar.close()
    return results


_KEY = re.compile(r"^(?P<name>.+)-[0-9a-f]{32}\.savnbake$")


def stale(done: list[SceneBake]) -> list[Path]:
    """Bakes in the folders of `done` for the same scenes (file names with the same scene part)
    under another key (older code or other audio settings): what `savn acoustics bake
    --prune` removes."""
    keep = {Path(d.path).resolve() for d in done}
    names: dict[Path, set[str]] = {}
    for d in done:
        m = _KEY.match(Path(d.path).name)
        if m:
            names.setdefault(Path(d.path).parent, set()).add(m["name"])
    out = []
    for folder, mine in names.items():
        for f in sorted(folder.glob("*.savnbake")):
            m = _KEY.match(f.name)
            if m and m["name"] in mine and f.resolve() not in keep:
                out.append(f)
    return out
