"""Measured heads for binaural rendering (the optional `hrtf` extra).

The engine's default head is a rigid sphere (Woodworth delays, Brown & Duda shadow). With
`audio.hrtf: kemar` in the env config (or `AudioSettings(hrtf="kemar")`) each discrete arrival
takes its ear delays and octave-band gains from the MIT KEMAR measurements (Gardner & Martin,
MIT Media Lab Perceptual Computing TR 280, 1994; normal pinna, 710 directions at 1.4 m, 44.1
kHz), as the `slab` package ships them (`slab/data/mit_kemar_normal_pinna.bz2`):

- ITD per direction: the lag of the right ear's HRIR behind the left's, from their
  cross-correlation upsampled 8x (the broadband ITD), split as -ITD/2 and +ITD/2 around the
  head centre;
- gains per ear and octave band (125 Hz - 8 kHz): the RMS magnitude of the HRTF over the
  octave, diffuse-field equalised (divided by its RMS over all directions, both ears, weighted
  by the solid angle of each elevation ring), so the ear-canal resonance common to every
  direction is removed and only the directional part remains.

The data file is read without importing `slab` (whose import needs an audio device library):
its pickle is opened with stand-ins for slab's classes.
"""

from __future__ import annotations

import bz2
import functools
import importlib.util
import pickle
from pathlib import Path

import numpy as np

from savn import _sim

BANDS_HZ = (125.0, 250.0, 500.0, 1000.0, 2000.0, 4000.0, 8000.0)
KEMAR_FILE = "mit_kemar_normal_pinna.bz2"
HEADS = ("kemar",)


class _Stub:
    def __setstate__(self, state):
        self.__dict__.update(state)


class _SlabUnpickler(pickle.Unpickler):
    def find_class(self, module, name):
        if module.split(".")[0] == "slab":
            return type(name, (_Stub,), {})
        return super().find_class(module, name)


def kemar_path() -> Path:
    """The KEMAR data file of the installed `slab` package."""
    spec = importlib.util.find_spec("slab")
    if spec is None or spec.origin is None:
        raise _sim.SavnError(
            "`audio.hrtf`: `kemar` needs the `slab` package (the MIT KEMAR data); install it with "
            "`pip install savn[hrtf]` (or `pip install slab==1.8.2`)"
        )
    path = Path(spec.origin).parent / "data" / KEMAR_FILE
    if not path.is_file():
        raise FileNotFoundError(f"`audio.hrtf`: the KEMAR data file {path} is missing")
    return path


def kemar_hrirs() -> tuple[np.ndarray, np.ndarray, float]:
    """(directions [N, 2] degrees (azimuth 0 front, 90 left; elevation), HRIRs [N, taps, 2]
    (left, right), sample rate) of the KEMAR set."""
    with bz2.BZ2File(kemar_path(), "r") as f:
        h = _SlabUnpickler(f).load()
    src = np.asarray(h.sources, dtype=np.float64)
    irs = np.stack([np.asarray(d.data, dtype=np.float64) for d in h.data])
    return src[:, :2].copy(), irs, float(h.samplerate)


def broadband_itd(ir: np.ndarray, fs: float, up: int = 8) -> float:
    """Lag (s) of the right ear's impulse response behind the left's: the peak of their
    cross-correlation, computed on an `up`-times finer grid (zero-padded spectra)."""
    n = ir.shape[0]
    m = 2 * n
    spec = np.fft.rfft(ir[:, 1], m) * np.conj(np.fft.rfft(ir[:, 0], m))
    xc = np.fft.irfft(spec, m * up)
    xc = np.concatenate([xc[-m * up // 2 :], xc[: m * up // 2]])
    return (int(np.argmax(xc)) - m * up // 2) / (fs * up)


@functools.cache
def kemar_table() -> dict:
    """The KEMAR head as the engine's `audio.hrtf` table (JSON-ready lists)."""
    dirs, irs, fs = kemar_hrirs()
    itd = np.array([broadband_itd(ir, fs) for ir in irs])
    nfft = 4096
    f = np.fft.rfftfreq(nfft, 1 / fs)
    mag2 = np.abs(np.fft.rfft(irs, nfft, axis=1)) ** 2  # [N, bins, 2]
    band = np.empty((len(dirs), 2, len(BANDS_HZ)))
    for b, fc in enumerate(BANDS_HZ):
        sel = (f >= fc / np.sqrt(2)) & (f < fc * np.sqrt(2))
        band[:, :, b] = mag2[:, sel, :].mean(axis=1)
    # Solid-angle weights: each elevation ring shares cos(elevation), evenly over its points.
    el = np.round(dirs[:, 1], 6)
    w = np.cos(np.radians(el))
    for e in np.unique(el):
        ring = el == e
        w[ring] /= ring.sum()
    w = np.maximum(w, 1e-9)
    diffuse = (w[:, None, None] * band).sum(axis=(0, 1)) / (2 * w.sum())  # [bands]
    gains = np.sqrt(band / diffuse[None, None, :])
    return {
        "name": "MIT KEMAR, normal pinna (Gardner & Martin 1994), from slab 1.8.2",
        "directions": dirs.tolist(),
        "delays": np.stack([-itd / 2, itd / 2], axis=1).tolist(),
        "gains": gains.tolist(),
    }


def table(name: str) -> dict:
    """The `audio.hrtf` table of a named head."""
    if name == "kemar":
        return kemar_table()
    raise _sim.SavnError(f"`audio.hrtf`: expected one of {', '.join(HEADS)} or null, got {name!r}")


def resolve_env(env: dict) -> dict:
    """`env` with a named head under `audio.hrtf` replaced by its table (a copy when changed)."""
    audio = env.get("audio")
    if isinstance(audio, dict) and isinstance(audio.get("hrtf"), str):
        return {**env, "audio": {**audio, "hrtf": table(audio["hrtf"])}}
    return env
