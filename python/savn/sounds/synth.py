"""The embedded synthetic bank: one procedural generator per class, all clips at one energy."""

from __future__ import annotations

import math

import numpy as np

from savn.sounds.bank import CLASSES, CLIP_SAMPLES, SAMPLE_RATE, Bank

SYNTH_RMS = 0.15
"""RMS of every synthetic clip: all clips have the same energy, as in the prepared ESC-50 bank,
and about the same level (the 400-clip ESC-50 bank comes out at RMS 0.149), so switching banks
does not shift the log1p spectrograms. Clips are float32 and not clipped: impulsive classes peak
above 1 (in both banks)."""

_N = CLIP_SAMPLES
_T = np.arange(_N) / SAMPLE_RATE
_F = np.fft.rfftfreq(_N, 1.0 / SAMPLE_RATE)


def _shaped_noise(rng: np.random.Generator, gain: np.ndarray, n: int = _N) -> np.ndarray:
    """White Gaussian noise shaped by amplitude `gain` over rfftfreq(n), unit RMS."""
    spec = (rng.standard_normal(n // 2 + 1) + 1j * rng.standard_normal(n // 2 + 1)) * gain
    x = np.fft.irfft(spec, n)
    return x / (np.sqrt(np.mean(x**2)) + 1e-12)


def _band(f: np.ndarray, lo: float, hi: float, slope: float = 4.0) -> np.ndarray:
    """Smooth band-pass amplitude (Butterworth-like magnitude of order `slope`)."""
    f = np.maximum(f, 1e-3)
    return 1.0 / np.sqrt((1 + (lo / f) ** (2 * slope)) * (1 + (f / hi) ** (2 * slope)))


def _modes(rng, freqs, decays, amps, n: int) -> np.ndarray:
    """Sum of exponentially damped sinusoids (a struck resonator), length n samples."""
    t = np.arange(n) / SAMPLE_RATE
    out = np.zeros(n)
    for f, d, a in zip(freqs, decays, amps, strict=True):
        if f < 0.48 * SAMPLE_RATE:
            out += a * np.exp(-t / d) * np.sin(2 * np.pi * f * t + rng.uniform(0, 2 * np.pi))
    return out


def _add(out: np.ndarray, ev: np.ndarray, at: float, gain: float = 1.0) -> None:
    i = int(round(at * SAMPLE_RATE))
    if 0 <= i < len(out):
        m = min(len(ev), len(out) - i)
        out[i : i + m] += gain * ev[:m]


def _burst(rng, dur: float, lo: float, hi: float, decay: float) -> np.ndarray:
    """A short band-limited noise burst with an exponential decay."""
    n = max(8, int(dur * SAMPLE_RATE))
    f = np.fft.rfftfreq(n, 1.0 / SAMPLE_RATE)
    x = np.fft.irfft(
        (rng.standard_normal(len(f)) + 1j * rng.standard_normal(len(f))) * _band(f, lo, hi), n
    )
    x /= np.abs(x).max() + 1e-12
    return x * np.exp(-np.arange(n) / SAMPLE_RATE / decay)


def _harmonics(f0, n_harm, rolloff, rng, wobble=0.0, wobble_hz=0.0) -> np.ndarray:
    """A harmonic tone, f0 slightly wobbling, harmonic k at amplitude k**-rolloff."""
    inst = f0 * (1 + wobble * np.sin(2 * np.pi * wobble_hz * _T + rng.uniform(0, 6.3)))
    phase = 2 * np.pi * np.cumsum(inst) / SAMPLE_RATE
    out = np.zeros(_N)
    for k in range(1, n_harm + 1):
        if k * f0 < 7800:
            out += k**-rolloff * rng.uniform(0.5, 1.0) * np.sin(k * phase + rng.uniform(0, 6.3))
    return out


def _vacuum_cleaner(rng):
    """Bright coloured noise (fan, a broad hump at 1-3 kHz) + motor harmonics + a blade whine."""
    alpha = rng.uniform(0.3, 0.9)
    hump = rng.uniform(900, 3000)
    gain = (
        _band(_F, 80, 7000, 2)
        * np.maximum(_F, 50) ** (-alpha / 2)
        * (1 + 2.5 * np.exp(-0.5 * (np.log(np.maximum(_F, 1) / hump) / 0.5) ** 2))
    )
    x = _shaped_noise(rng, gain)
    motor = _harmonics(
        rng.uniform(110, 260), 14, rng.uniform(0.6, 1.2), rng, 0.004, rng.uniform(2, 6)
    )
    whine = np.sin(2 * np.pi * rng.uniform(3000, 6500) * _T) * rng.uniform(0.05, 0.2)
    env = 1 + rng.uniform(0, 0.08) * np.sin(2 * np.pi * rng.uniform(0.5, 3) * _T)
    return env * (x + rng.uniform(0.15, 0.4) * motor / np.abs(motor).max() + whine)


def _washing_machine(rng):
    """Dark (brown) noise + a low motor hum with harmonics + slow rhythmic water sloshing."""
    x = _shaped_noise(rng, _band(_F, 30, rng.uniform(600, 1500), 2) / np.maximum(_F, 30) ** 0.5)
    hum = _harmonics(rng.uniform(45, 110), 8, rng.uniform(0.8, 1.5), rng, 0.01, rng.uniform(0.5, 2))
    slosh_rate = rng.uniform(0.9, 2.5)
    slosh_env = (
        0.5 + 0.5 * np.sin(2 * np.pi * slosh_rate * _T + rng.uniform(0, 6.3))
    ) ** rng.uniform(2, 4)
    slosh = (
        _shaped_noise(rng, _band(_F, rng.uniform(200, 400), rng.uniform(1200, 2500), 2)) * slosh_env
    )
    out = x * rng.uniform(0.4, 0.8) + 0.5 * hum / np.abs(hum).max() + rng.uniform(0.5, 1.0) * slosh
    # the drum's thump once per revolution
    thump = _modes(rng, [rng.uniform(60, 140)], [0.06], [1.0], 3000)
    for at in np.arange(rng.uniform(0, 1 / slosh_rate), 1.0, 1 / slosh_rate):
        _add(out, thump, at, rng.uniform(0.3, 0.8))
    return out


def _door_wood_knock(rng):
    """2-5 knocks: wooden modes (150-1200 Hz) struck, damped in tens of ms, a click on top."""
    out = np.zeros(_N)
    n = rng.integers(2, 6)
    freqs = np.sort(rng.uniform(150, 1200, rng.integers(3, 6)))
    decays = rng.uniform(0.012, 0.05, len(freqs))
    amps = rng.uniform(0.3, 1.0, len(freqs))
    at = rng.uniform(0.03, 0.25)
    gap = rng.uniform(0.12, 0.28)
    for _ in range(n):
        ev = _modes(rng, freqs * rng.uniform(0.97, 1.03), decays, amps, 2400)
        ev[:48] += _burst(rng, 0.003, 300, 4000, 0.001) * 0.6
        _add(out, ev, at, rng.uniform(0.6, 1.0))
        at += gap * rng.uniform(0.85, 1.15)
    return out + 0.002 * rng.standard_normal(_N)


def _can_opening(rng):
    """The tab's click, the pop (broadband burst + a ring at 1.5-4 kHz), then a decaying fizz
    of high-passed noise and tiny bubble crackles."""
    out = np.zeros(_N)
    t0 = rng.uniform(0.05, 0.3)
    _add(out, _burst(rng, 0.004, 1000, 6000, 0.001), t0 - rng.uniform(0.02, 0.05), 0.3)
    pop = _burst(rng, rng.uniform(0.006, 0.015), 200, 7500, 0.004)
    pop = np.concatenate([pop, np.zeros(800)])
    pop += _modes(rng, [rng.uniform(1500, 4000)], [rng.uniform(0.01, 0.03)], [0.5], len(pop))
    _add(out, pop, t0)
    tau = rng.uniform(0.15, 0.5)
    tt = np.maximum(_T - t0, 0)
    fizz_env = (tt > 0) * np.exp(-tt / tau) * (1 - np.exp(-tt / 0.005))
    fizz = _shaped_noise(rng, _band(_F, rng.uniform(2500, 4000), 7800, 3))
    out += rng.uniform(0.1, 0.25) * fizz * fizz_env
    n_bub = rng.integers(40, 160)
    bub = _modes(rng, [5000.0], [0.0008], [1.0], 80)
    for at in t0 + rng.exponential(tau, n_bub):
        _add(
            out,
            bub * rng.uniform(0.5, 1.5) ** 0,
            at,
            rng.uniform(0.05, 0.3) * math.exp(-(at - t0) / tau),
        )
    return out + 0.001 * rng.standard_normal(_N)


def _click(rng, lo, hi, decay, n=160):
    """A short bright transient: a few damped modes between lo and hi Hz."""
    k = rng.integers(2, 4)
    return _modes(
        rng, rng.uniform(lo, hi, k), rng.uniform(0.5, 1.5, k) * decay, rng.uniform(0.5, 1, k), n
    )


def _mouse_click(rng):
    """1-4 clicks, each a press and a release 40-120 ms apart: tiny, bright transients."""
    out = np.zeros(_N)
    lo, hi = rng.uniform(2500, 4000), rng.uniform(5000, 7500)
    at = rng.uniform(0.05, 0.3)
    for _ in range(rng.integers(1, 5)):
        _add(out, _click(rng, lo, hi, 0.0015), at, rng.uniform(0.7, 1.0))
        _add(
            out,
            _click(rng, lo * 0.9, hi * 0.9, 0.0012),
            at + rng.uniform(0.04, 0.12),
            rng.uniform(0.3, 0.7),
        )
        at += rng.uniform(0.15, 0.35)
    return out + 0.0005 * rng.standard_normal(_N)


def _clock_alarm(rng):
    """Beeping tones: an electronic beeper (square-ish tone 1.8-4.2 kHz, beeps in groups) or a
    bell ringing (a hammer trilling at 12-25 Hz on an inharmonic bell)."""
    if rng.uniform() < 0.7:
        f = rng.uniform(1800, 4200)
        tone = sum(np.sin(2 * np.pi * k * f * _T) / k for k in (1, 3, 5) if k * f < 7800)
        on_s, off_s = rng.uniform(0.04, 0.12), rng.uniform(0.04, 0.12)
        group = rng.integers(2, 6)
        pause = rng.uniform(0.1, 0.3)
        period = group * (on_s + off_s) + pause
        ph = (_T + rng.uniform(0, period)) % period
        k = ph // (on_s + off_s)
        gate = (k < group) & ((ph % (on_s + off_s)) < on_s)
        ramp = np.convolve(gate.astype(float), np.hanning(64) / np.hanning(64).sum(), "same")
        return tone * ramp + 0.002 * rng.standard_normal(_N)
    f = rng.uniform(1500, 3500)
    ratios = np.array([1.0, 2.32, 3.1, 4.16])
    rate = rng.uniform(12, 25)
    out = np.zeros(_N)
    strike = _modes(rng, f * ratios, [0.08, 0.05, 0.04, 0.03], [1, 0.6, 0.4, 0.3], 4000)
    for at in np.arange(rng.uniform(0, 0.05), 1.0, 1 / rate):
        _add(out, strike, at, rng.uniform(0.8, 1.0))
    return out


def _keyboard_typing(rng):
    """Keystrokes at 6-14 per second, irregular: a low key-bottom thump plus a mid click, and
    a softer release click."""
    out = np.zeros(_N)
    rate = rng.uniform(6, 14)
    at = rng.uniform(0, 0.1)
    lo, hi = rng.uniform(700, 1500), rng.uniform(2000, 3500)
    while at < 1.0:
        thump = _modes(rng, rng.uniform(150, 600, 2), rng.uniform(0.004, 0.012, 2), [1, 0.5], 480)
        ev = thump + 0.8 * _click(rng, lo, hi, 0.003, 480)
        _add(out, ev, at, rng.uniform(0.5, 1.0))
        _add(
            out,
            _click(rng, lo, hi, 0.002, 320),
            at + rng.uniform(0.03, 0.08),
            rng.uniform(0.15, 0.4),
        )
        at += rng.exponential(1 / rate) * 0.6 + 0.4 / rate
    return out + 0.001 * rng.standard_normal(_N)


def _glass_breaking(rng):
    """An impact noise burst, then shards: inharmonic partials (1.5-7.8 kHz) with random onsets
    and decays of tens to hundreds of ms."""
    out = np.zeros(_N)
    t0 = rng.uniform(0.02, 0.2)
    _add(out, _burst(rng, rng.uniform(0.03, 0.08), 500, 7800, rng.uniform(0.01, 0.03)), t0)
    n = rng.integers(15, 45)
    spread = rng.uniform(0.05, 0.3)
    for at in t0 + rng.exponential(spread, n):
        k = rng.integers(2, 5)
        f = rng.uniform(1500, 7800, k)
        ev = _modes(rng, f, rng.uniform(0.02, 0.2, k), rng.uniform(0.2, 1, k), 4000)
        _add(out, ev, at, rng.uniform(0.1, 0.5) * math.exp(-(at - t0) / (3 * spread)))
    return out + 0.001 * rng.standard_normal(_N)


def _clock_tick(rng):
    """Periodic clicks, very regular (period 0.15-0.5 s), alternating tick and tock pitch."""
    out = np.zeros(_N)
    period = rng.uniform(0.15, 0.5)
    f_tick = rng.uniform(2000, 5000, 3)
    tock = rng.uniform(0.75, 0.92)
    body = rng.uniform(800, 1600)
    dec = rng.uniform(0.002, 0.006)
    for i, at in enumerate(np.arange(rng.uniform(0, period), 1.0, period)):
        f = f_tick * (tock if i % 2 else 1.0)
        ev = _modes(
            rng, list(f) + [body], [dec, dec * 0.8, dec * 0.6, 0.01], [1, 0.6, 0.4, 0.3], 800
        )
        _add(out, ev, at + rng.normal(0, 0.0005), rng.uniform(0.9, 1.0))
    return out + 0.0005 * rng.standard_normal(_N)


def _door_wood_creaks(rng):
    """Stick-slip friction: a pulse train whose rate sweeps slowly (80-900 Hz, up, down or
    both) with jitter, exciting wooden body resonances; 0.4-0.9 s long, faded in and out."""
    dur = rng.uniform(0.4, 0.9)
    t0 = rng.uniform(0.02, 1.0 - dur)
    f_a, f_b = rng.uniform(80, 350), rng.uniform(200, 900)
    shape = rng.integers(3)
    u = np.clip((_T - t0) / dur, 0, 1)
    curve = u if shape == 0 else (1 - u if shape == 1 else np.sin(np.pi * u))
    f_inst = f_a + (f_b - f_a) * curve
    f_inst *= 1 + 0.03 * np.sin(2 * np.pi * rng.uniform(3, 9) * _T)
    phase = np.cumsum(f_inst) / SAMPLE_RATE
    pulses = np.zeros(_N)
    idx = np.flatnonzero(np.diff(np.floor(phase)) > 0)
    pulses[idx] = rng.uniform(0.6, 1.0, len(idx))
    k = rng.integers(3, 6)
    ir = _modes(
        rng, rng.uniform(300, 2500, k), rng.uniform(0.003, 0.01, k), rng.uniform(0.3, 1, k), 400
    )
    x = np.fft.irfft(np.fft.rfft(pulses, 2 * _N) * np.fft.rfft(ir, 2 * _N), 2 * _N)[:_N]
    env = np.sin(np.pi * u) ** 0.5 * ((_T >= t0) & (_T <= t0 + dur))
    return x * env + 0.001 * rng.standard_normal(_N)


SYNTH_GENERATORS = {
    "vacuum_cleaner": _vacuum_cleaner,
    "door_wood_knock": _door_wood_knock,
    "can_opening": _can_opening,
    "mouse_click": _mouse_click,
    "clock_alarm": _clock_alarm,
    "keyboard_typing": _keyboard_typing,
    "glass_breaking": _glass_breaking,
    "washing_machine": _washing_machine,
    "clock_tick": _clock_tick,
    "door_wood_creaks": _door_wood_creaks,
}
"""One generator per class: `f(rng) -> 16000 samples`; every call draws new parameters."""


def synth_clip(class_name: str, seed: int, instance: int) -> np.ndarray:
    """One synthetic clip (float32 [16000], RMS `SYNTH_RMS`). Deterministic in (class, seed,
    instance): the generator is `numpy.random.default_rng([seed, class_id, instance])`, so
    instance i is the same whatever `per_class` a bank is built with."""
    if class_name not in SYNTH_GENERATORS:
        raise ValueError(f"unknown class {class_name!r}; expected one of {CLASSES}")
    rng = np.random.default_rng([seed, CLASSES.index(class_name), instance])
    x = SYNTH_GENERATORS[class_name](rng)
    x = x - x.mean()
    return (x * (SYNTH_RMS / np.sqrt(np.mean(x**2)))).astype(np.float32)


def synth_bank(seed: int = 0, per_class: int = 40, split_seed: int | None = None) -> Bank:
    """The embedded default bank: `per_class` procedurally synthesised clips of each class of
    `CLASSES` (instance parameters randomised: tone frequencies, rates, decays, spectra,
    timings; see each `_<class>` generator), all at the same energy. Deterministic in `seed`;
    unheard splits seeded by `split_seed` (default `seed`). 400 clips take about a second."""
    if per_class < 1:
        raise ValueError(f"per_class {per_class}: expected at least 1")
    clips, class_ids, meta = [], [], []
    for cid, cname in enumerate(CLASSES):
        for i in range(per_class):
            clips.append(synth_clip(cname, seed, i))
            class_ids.append(cid)
            meta.append(
                {
                    "id": f"synth-{cname}-{i}",
                    "class": cname,
                    "source_file": None,
                    "offset_s": 0.0,
                    "instance": i,
                }
            )
    return Bank(
        np.stack(clips),
        np.array(class_ids, dtype=np.int64),
        CLASSES,
        meta,
        name="synth",
        split_seed=seed if split_seed is None else split_seed,
        info={"seed": seed, "per_class": per_class, "rms": SYNTH_RMS},
    )
