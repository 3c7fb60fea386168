"""Geometric binaural acoustics without an environment: RIRs, mixtures, spectrograms, fields.

Everything runs in the Rust core (`savn._sim`) with the GIL released. Coordinates are metres in
the world frame (x east, y north, z up); a heading of 0 faces +y and turning left adds pi/2.
Audio is 16 kHz float32; binaural arrays are [left, right].

The engine (see `crates/savn-sim/src/acoustics/`): direct sound with occlusion, transmission
through walls and diffraction through openings (Maekawa), image sources over walls, floor and
ceiling with visibility checks, a ray-traced late tail synthesised as octave-band noise,
Woodworth ITD and the Brown & Duda (1998) spherical-head shadow per arrival.
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Sequence

import numpy as np

from savn import _sim, hrtf

SAMPLE_RATE = 16000
SPEED_OF_SOUND = 343.0
SPECTROGRAM_SHAPE = (2, 65, 26)

AudioRenderer = _sim.AudioRenderer


@dataclasses.dataclass(frozen=True)
class AudioSettings:
    """Engine settings (the `audio` section of the env config); `None` keeps the default."""

    rir_seconds: float | None = None
    """RIR length in seconds (default 1.0; the tail beyond is faded out)."""
    ism_order: int | None = None
    """Image-source order over walls, floor and ceiling (default 3)."""
    rays: int | None = None
    """Rays traced per source for the late tail (default 500; 0 = no tail)."""
    receiver_radius: float | None = None
    """Half the largest cell edge of the ray-traced late field in metres (default 0.5: cells of
    at most 1 m, interpolated at each receiver)."""
    ear_height: float | None = None
    """Height of the agent's ears in metres (default 1.5)."""
    head_radius: float | None = None
    """Spherical head radius in metres (default 0.0875)."""
    hrtf: str | None = None
    """A measured head instead of the sphere: `"kemar"` (the `hrtf` extra, `savn.hrtf`)."""
    seed: int | None = None
    """Seed of the ray tracer and tail noise (default 0)."""

    def to_json(self) -> str | None:
        d = {k: v for k, v in dataclasses.asdict(self).items() if v is not None}
        if "hrtf" in d:
            d["hrtf"] = hrtf.table(d["hrtf"])
        return json.dumps(d) if d else None


def _settings(settings: AudioSettings | None, **kw) -> str | None:
    base = settings or AudioSettings()
    extra = {k: v for k, v in kw.items() if v is not None}
    return dataclasses.replace(base, **extra).to_json()


def _xyz(name: str, p: Sequence[float]) -> tuple[float, float, float]:
    a = np.asarray(p, dtype=np.float64).reshape(-1)
    if a.shape != (3,):
        raise _sim.SavnError(f"`{name}`: expected 3 coordinates (x, y, z), got shape {a.shape}")
    return float(a[0]), float(a[1]), float(a[2])


def rir(
    scene,
    source_xyz: Sequence[float],
    receiver_xyz: Sequence[float],
    heading_rad: float = 0.0,
    binaural: bool = True,
    *,
    seconds: float | None = None,
    ism_order: int | None = None,
    rays: int | None = None,
    settings: AudioSettings | None = None,
) -> np.ndarray:
    """Room impulse response from a source point to a receiver (the agent's head) at
    `heading_rad`: float32 [2, L] binaural (left, right), or [1, L] omnidirectional when
    `binaural=False` (no head: for RT60 and free-field checks). L = seconds * 16000."""
    cfg = _settings(settings, rir_seconds=seconds, ism_order=ism_order, rays=rays)
    return _sim.acoustics_rir(
        scene,
        _xyz("source_xyz", source_xyz),
        _xyz("receiver_xyz", receiver_xyz),
        float(heading_rad),
        bool(binaural),
        cfg,
    )


def mix(
    scene,
    sources_xyz,
    clips,
    receiver_xyz: Sequence[float],
    heading_rad: float = 0.0,
    binaural: bool = True,
    *,
    sample_rate: int = SAMPLE_RATE,
    settings: AudioSettings | None = None,
) -> np.ndarray:
    """What the agent hears for one step: the mean over sources of clip (*) RIR, first second
    kept. `sources_xyz` [S, 3], `clips` [S, 16000] float32 (1 s at 16 kHz). Returns [2, 16000]
    (or [1, 16000] when not binaural)."""
    src = np.ascontiguousarray(np.asarray(sources_xyz, dtype=np.float64).reshape(-1, 3))
    c = np.asarray(clips)
    if c.ndim == 1:
        c = c[None]
    if c.dtype != np.float32:
        raise _sim.AudioError(f"audio `clips`: expected float32 samples, got {c.dtype}")
    return _sim.acoustics_mix(
        scene,
        src,
        np.ascontiguousarray(c),
        _xyz("receiver_xyz", receiver_xyz),
        float(heading_rad),
        bool(binaural),
        int(sample_rate),
        settings.to_json() if settings else None,
    )


def spectrogram(waveform) -> np.ndarray:
    """The observation recipe per channel of a [C, 16000] float32 waveform: |STFT| (n_fft 512,
    hop 160, periodic Hann 400 centred in the frame, librosa-0.7-style centred frames with
    reflect padding), 4x4 mean pooling with zero padding (skimage block_reduce), log1p ->
    float32 [C, 65, 26]."""
    w = np.asarray(waveform)
    if w.ndim == 1:
        w = w[None]
    if w.dtype != np.float32:
        raise _sim.AudioError(f"audio `waveform`: expected float32 samples, got {w.dtype}")
    if w.ndim != 2:
        raise _sim.AudioError(f"audio `waveform`: expected shape [channels, 16000], got {w.shape}")
    return _sim.acoustics_spectrogram(np.ascontiguousarray(w))


def field(scene, source_xyz: Sequence[float], settings: AudioSettings | None = None) -> np.ndarray:
    """Energy (linear, omnidirectional, band average) at every navigation node for one source:
    the audio-field map. Index i is node i of `scene.graph()`."""
    return _sim.acoustics_field(
        scene, _xyz("source_xyz", source_xyz), settings.to_json() if settings else None
    )


def line_of_sight_itd(source_xyz, receiver_xyz, heading_rad: float, head_radius: float = 0.0875):
    """Woodworth's interaural time difference (seconds, right ear behind left) for sound arriving
    along the straight line from `source_xyz` to a head at `receiver_xyz` facing `heading_rad`:
    the core's binaural model, without walls (what a listener would hear in free field)."""
    return _sim.acoustics_line_of_sight_itd(
        _xyz("source_xyz", source_xyz),
        _xyz("receiver_xyz", receiver_xyz),
        float(heading_rad),
        float(head_radius),
    )


def test_clips() -> np.ndarray:
    """Two 1 s test sounds, float32 [2, 16000]: a warbling harmonic tone and bursts of bright
    noise (clear onsets). For listening checks and benchmarks."""
    fs = SAMPLE_RATE
    t = np.arange(fs) / fs
    f = 440 * (1 + 0.05 * np.sin(2 * np.pi * 5 * t))
    tone = sum(np.sin(2 * np.pi * k * np.cumsum(f) / fs) / k for k in range(1, 6))
    tone *= 0.5 * (1 + np.sin(2 * np.pi * 2 * t))
    rng = np.random.default_rng(0)
    noise = rng.standard_normal(fs) * (np.sin(2 * np.pi * 3 * t) > 0.3)
    noise = np.diff(noise, prepend=0.0)
    clips = np.stack([tone / np.abs(tone).max(), noise / np.abs(noise).max()]) * 0.5
    return clips.astype(np.float32)


def gcc_phat_lag(left: np.ndarray, right: np.ndarray, max_lag: int = 12) -> float:
    """Lag (seconds) of the right channel behind the left by GCC-PHAT cross-correlation, which
    weights all frequencies equally and so locks onto the first (direct or diffracted) arrival
    rather than onto the reverberation. `max_lag` bounds the search in samples (a head of
    8.75 cm gives |ITD| <= 0.66 ms, 10.5 samples)."""
    n = len(left)
    x = np.fft.rfft(right, 2 * n) * np.conj(np.fft.rfft(left, 2 * n))
    xc = np.fft.irfft(x / np.maximum(np.abs(x), 1e-12))
    xc = np.concatenate([xc[-n:], xc[:n]])
    k = int(np.argmax(xc[n - max_lag : n + max_lag])) + n - max_lag
    return (k - n) / SAMPLE_RATE


@dataclasses.dataclass(frozen=True)
class ListenStep:
    """One step of `listen_along_path`."""

    node: int
    heading_rad: float
    target_azimuth_rad: float
    """Direction of the target relative to the heading (straight line; left positive)."""
    target_itd: float
    """Measured ITD (s) of the target alone, first 10 ms after its onset (precedence)."""
    line_of_sight_itd: float
    """Woodworth's ITD (s) for the straight line to the target (differs via a door)."""
    level_difference_db: float
    """Left minus right level of the whole mixture (dB)."""


def listen_along_path(scene, steps: int, height: float = 1.5, progress: bool = True):
    """What the agent hears walking the core's shortest path from node 0 to the farthest
    reachable node (the target, playing noise bursts) with a distractor (a tone) halfway along
    it: (binaural audio float32 [steps * 16000, 2], one `ListenStep` per step)."""
    from tqdm import tqdm

    from savn.vision import farthest_node, path_poses

    start = 0
    target = farthest_node(scene, start)
    geo = scene.geodesic_from(start)
    reach = np.flatnonzero(np.isfinite(geo))
    distractor = int(reach[np.argmin(np.abs(geo[reach] - geo[target] / 2))])
    full = scene.shortest_path(start, target)
    path = full[: max(1, steps)]
    poses = path_poses(scene, full)[: len(path)]
    pos = scene.graph()["positions"]
    clips = test_clips()[::-1].copy()  # target: noise bursts; distractor: tone
    srcs = np.array([[*pos[target], height], [*pos[distractor], height]])
    audio, rows = [], []
    for node, (x, y, heading) in zip(
        tqdm(path, desc="listen", unit="step", disable=not progress), poses, strict=True
    ):
        ear = (x, y, height)
        w = mix(scene, srcs, clips, ear, heading)
        audio.append(w.T)
        rel = srcs[0, :2] - (x, y)
        az = (np.arctan2(-rel[0], rel[1]) - heading + np.pi) % (2 * np.pi) - np.pi
        lvl = 10 * np.log10(np.mean(w[0] ** 2) / max(np.mean(w[1] ** 2), 1e-20))
        tw = mix(scene, srcs[:1], clips[:1], ear, heading)
        env = np.abs(tw).max(axis=0)
        on = int(np.argmax(env > 0.2 * env.max()))
        win = slice(max(on - 32, 0), on + 128)
        rows.append(
            ListenStep(
                node=int(node),
                heading_rad=float(heading),
                target_azimuth_rad=float(az),
                target_itd=gcc_phat_lag(tw[0, win], tw[1, win]),
                line_of_sight_itd=line_of_sight_itd(srcs[0], ear, heading),
                level_difference_db=float(lvl),
            )
        )
    return np.concatenate(audio).astype(np.float32), rows


def schroeder_db(h: np.ndarray) -> np.ndarray:
    """Schroeder backward-integrated energy decay curve of an impulse response, in dB (0 at t=0)."""
    e = np.asarray(h, dtype=np.float64) ** 2
    edc = np.cumsum(e[::-1])[::-1]
    edc = edc / max(edc[0], 1e-300)
    return 10.0 * np.log10(np.maximum(edc, 1e-300))


def rt60(h: np.ndarray, fs: int = SAMPLE_RATE, decay_db: float = 20.0) -> float:
    """Reverberation time (s) of an impulse response from the Schroeder curve: a line fitted
    between -5 dB and -(5 + decay_db) dB, extrapolated to -60 dB (T20 by default, T30 with
    decay_db=30). Raises ValueError when the curve does not decay that far."""
    edc = schroeder_db(np.asarray(h).reshape(-1))
    lo, hi = -5.0, -5.0 - decay_db
    i0 = int(np.argmax(edc <= lo))
    i1 = int(np.argmax(edc <= hi))
    if edc[-1] > hi or i1 <= i0:
        raise ValueError(f"rt60: the decay curve does not reach {hi} dB")
    t = np.arange(i0, i1) / fs
    slope, _ = np.polyfit(t, edc[i0:i1], 1)
    if slope >= 0:
        raise ValueError("rt60: the decay curve does not decay")
    return float(-60.0 / slope)
