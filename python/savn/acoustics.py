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

from savn import _sim

SAMPLE_RATE = 16000
SPEED_OF_SOUND = 343.0
SPECTROGRAM_SHAPE = (2, 65, 26)

AudioRenderer = _sim.AudioRenderer


@dataclasses.dataclass(frozen=True)
class AudioSettings:
    """Engine settings (the `audio` section of the env config); `None` keeps the default."""

    rir_seconds: float | None = None
    """RIR length in seconds (default 0.5; the tail beyond is faded out)."""
    ism_order: int | None = None
    """Image-source order over walls, floor and ceiling (default 3)."""
    rays: int | None = None
    """Rays traced per source for the late tail (default 2000; 0 = no tail)."""
    receiver_radius: float | None = None
    """Receiver sphere radius of the ray tracer in metres (default 0.5)."""
    ear_height: float | None = None
    """Height of the agent's ears in metres (default 1.5)."""
    head_radius: float | None = None
    """Spherical head radius in metres (default 0.0875)."""
    seed: int | None = None
    """Seed of the ray tracer and tail noise (default 0)."""

    def to_json(self) -> str | None:
        d = {k: v for k, v in dataclasses.asdict(self).items() if v is not None}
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
