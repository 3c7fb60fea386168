"""Anti-aliased resampling to the bank rate and the report's 1 s window rule."""

from __future__ import annotations

import math

import numpy as np

from savn import AudioError
from savn.sounds.bank import SAMPLE_RATE

WINDOW_HOP_S = 0.05
"""Hop of the sliding 1 s window in `select_window` (seconds; 800 samples at 16 kHz)."""


def _kaiser_lowpass(up: int, down: int) -> tuple[np.ndarray, int]:
    """The polyphase filter of `scipy.signal.resample_poly`'s default design: a Kaiser
    (beta 5) windowed sinc, 2 * 10 * max(up, down) + 1 taps, cut-off at the lower Nyquist,
    unit DC gain times `up`."""
    max_rate = max(up, down)
    half_len = 10 * max_rate
    n = np.arange(2 * half_len + 1) - half_len
    fc = 1.0 / max_rate
    h = fc * np.sinc(fc * n) * np.kaiser(2 * half_len + 1, 5.0)
    return h * (up / h.sum()), half_len


def resample(x: np.ndarray, sr_in: int, sr_out: int = SAMPLE_RATE) -> np.ndarray:
    """Anti-aliased rational resampling (polyphase FIR, `scipy.signal.resample_poly`'s default
    Kaiser design, reimplemented in numpy so savn does not depend on scipy).

    Zero-phase (no delay), output length ceil(len(x) * sr_out / sr_in), float64. 44.1 kHz ->
    16 kHz is up 160 / down 441 with an 8821-tap filter whose gain is -0.01 dB at 6 kHz,
    -0.25 dB at 7 kHz, -6 dB at 8 kHz (the new Nyquist), -31 dB at 9 kHz, -57 dB at 10 kHz and
    below -54 dB beyond: what lies 8-9 kHz folds, attenuated, into 7-8 kHz only; nothing
    aliases below 7 kHz. This is also the resampler of the published 16 kHz ESC-50 copy, so
    banks made from either agree (tests/test_sounds.py: same windows, correlation >= 0.993)."""
    x = np.asarray(x, dtype=np.float64)
    if sr_in == sr_out:
        return x.copy()
    g = math.gcd(int(sr_in), int(sr_out))
    up, down = int(sr_out) // g, int(sr_in) // g
    h, half_len = _kaiser_lowpass(up, down)
    q = -(-len(h) // up)  # taps per phase
    hp = np.zeros(q * up)
    hp[: len(h)] = h
    n_out = -(-len(x) * up // down)
    # y[n] = sum_j h[j] x_up[n*down + half_len - j], x_up = x zero-stuffed by `up`: only taps
    # j = r + up*k with r = (n*down + half_len) mod up meet a sample, x[i0 - k].
    xpad = np.concatenate([np.zeros(q), x, np.zeros(q)])
    y = np.empty(n_out)
    ks = np.arange(q)
    block = max(1, (1 << 20) // q)
    for start in range(0, n_out, block):
        n = np.arange(start, min(n_out, start + block), dtype=np.int64)
        pos = n * down + half_len
        r = pos % up
        i0 = (pos - r) // up
        taps = hp[r[:, None] + up * ks[None, :]]
        idx = i0[:, None] - ks[None, :] + q
        np.clip(idx, 0, len(xpad) - 1, out=idx)
        y[start : start + len(n)] = np.einsum("ij,ij->i", taps, xpad[idx])
    return y


def window_energies(x: np.ndarray, sr: int = SAMPLE_RATE, hop_s: float = WINDOW_HOP_S):
    """(starts, mean-square energy of each 1 s window starting there, clip mean square)."""
    x = np.asarray(x, dtype=np.float64)
    w = sr
    hop = max(1, round(hop_s * sr))
    cs = np.concatenate([[0.0], np.cumsum(x * x)])
    starts = np.arange(0, len(x) - w + 1, hop)
    return starts, (cs[starts + w] - cs[starts]) / w, cs[-1] / len(x)


def select_window(x: np.ndarray, sr: int = SAMPLE_RATE, hop_s: float = WINDOW_HOP_S):
    """The report's chunk rule: a 1 s window whose energy is not below the clip's average.

    Windows start every `hop_s` (50 ms) from 0; the chosen one is the window of highest mean
    square, ties to the earliest. For clips of a whole number of seconds (ESC-50: 5 s) this
    always meets the rule: the disjoint windows at 0, 1, 2, ... s are on the grid and their
    mean is the clip average, so the largest is at least that. The maximum (rather than, say,
    the first window over the threshold) is stable across copies of a clip at different
    sample rates: the 44.1 kHz originals and their 16 kHz copies pick the same window.

    Returns (start sample, window energy / clip average energy)."""
    starts, e, avg = window_energies(x, sr, hop_s)
    if len(starts) == 0:
        raise AudioError(f"clip of {len(x)} samples at {sr} Hz is shorter than 1 s")
    i = int(np.argmax(e))
    return int(starts[i]), float(e[i] / avg) if avg > 0 else 0.0
