"""Fidelity tests of the acoustic engine against textbook acoustics and an independent
numpy/scipy implementation of the spectrogram recipe (issue #3)."""

from __future__ import annotations

import importlib.util
import json

import numpy as np
import pytest
import savn
from savn import acoustics, scene

FS = 16000
C = 343.0


def _eyring(w, d, h, a):
    v, s = w * d * h, 2 * (w * d + w * h + d * h)
    return 0.161 * v / (-s * np.log(1 - a))


def _omni(room, src, rcv, seconds=1.2, **kw):
    return acoustics.rir(room, src, rcv, 0.0, binaural=False, seconds=seconds, **kw)[0]


# ---------------------------------------------------------------- reverberation


def _pyroomacoustics_rt60(src, rcv) -> float:
    """T20 of pyroomacoustics' hybrid ISM(3) + ray tracing in the same room, measured now."""
    pytest.importorskip("pyroomacoustics")
    from savn.bench.audio import pyroomacoustics_rir

    return acoustics.rt60(pyroomacoustics_rir((6, 5, 3), 0.2, src, rcv), decay_db=20)


def test_shoebox_rt60_between_eyring_and_pyroomacoustics():
    src, rcv = (2.0, 1.5, 1.5), (4.5, 3.5, 1.2)
    h = _omni(scene.shoebox(6, 5, 3, absorption=0.2), src, rcv, seconds=1.5)
    t20 = acoustics.rt60(h, decay_db=20)
    t30 = acoustics.rt60(h, decay_db=30)
    # Eyring's diffuse-field prediction is the lower bound for a specular shoebox; a hybrid
    # image-source + ray-tracing reference of the same room the upper one.
    eyring = _eyring(6, 5, 3, 0.2)
    reference = _pyroomacoustics_rt60(src, rcv)
    for t in (t20, t30):
        assert 0.9 * eyring <= t <= 1.1 * max(reference, eyring), (t20, t30, eyring, reference)


BANDS = (125, 250, 500, 1000, 2000, 4000, 8000)
ONE_OCTAVE = [0.6, 0.6, 0.6, 0.06, 0.6, 0.6, 0.6]


def _octave_t30(h, fc) -> float:
    """T30 of `h` in the octave band around `fc`: one analysis filter for every RIR compared,
    a zero-phase 4th-order Butterworth band-pass between fc / sqrt 2 and fc sqrt 2 (run
    forwards and backwards, so 8th order in magnitude)."""
    from scipy.signal import butter, sosfiltfilt

    sos = butter(4, [fc / np.sqrt(2), fc * np.sqrt(2)], btype="band", fs=FS, output="sos")
    return acoustics.rt60(sosfiltfilt(sos, np.asarray(h, dtype=np.float64)), decay_db=30)


def test_one_reverberant_octave_t30_matches_pyroomacoustics():
    # Issue 9, defect 7: a shoebox that reverberates in one octave only (absorption 0.06 at
    # 1 kHz, 0.6 elsewhere). savn's RIR and pyroomacoustics' hybrid ISM(3) + ray tracing of the
    # same room, both analysed by the same octave filter, read the same T30 within 15 % at 1 kHz
    # and in its neighbours (where the old tail masks, spreading 1 kHz over two octaves, read
    # 3.35 s against 1.19 s at 500 Hz).
    pra = pytest.importorskip("pyroomacoustics")
    pytest.importorskip("scipy")
    dims, src, rcv = (6.0, 5.0, 3.0), (2.0, 1.5, 1.5), (4.5, 3.5, 1.2)
    d = json.loads(scene.shoebox(*dims).to_json())
    d["materials"][0]["absorption"] = ONE_OCTAVE
    d["materials"][0]["scattering"] = [0.0] * 7
    ours = _omni(scene.from_json(json.dumps(d)), src, rcv, seconds=3.0, rays=20000)
    room = pra.ShoeBox(
        list(dims),
        fs=FS,
        materials=pra.Material(
            energy_absorption={"coeffs": ONE_OCTAVE, "center_freqs": list(BANDS)},
            scattering=0.0,
        ),
        max_order=3,
        air_absorption=True,
    )
    room.set_ray_tracing(n_rays=20000, receiver_radius=0.5)
    room.add_source(list(src))
    room.add_microphone(list(rcv))
    room.compute_rir()
    theirs = np.asarray(room.rir[0][0])
    report = []
    ok = True
    for fc in (500, 1000, 2000):
        a, b = _octave_t30(ours, fc), _octave_t30(theirs, fc)
        ok &= abs(a / b - 1) <= 0.15
        report.append(f"{fc} Hz: savn {a:.2f} s, pyroomacoustics {b:.2f} s")
    print("; ".join(report))
    assert ok, "; ".join(report)


def test_rt60_moves_the_right_way():
    src, rcv = (2.0, 1.5, 1.5), (4.5, 3.5, 1.2)
    base = acoustics.rt60(_omni(scene.shoebox(6, 5, 3, absorption=0.2), src, rcv))
    more_abs = acoustics.rt60(_omni(scene.shoebox(6, 5, 3, absorption=0.4), src, rcv))
    bigger = acoustics.rt60(_omni(scene.shoebox(10, 8, 3, absorption=0.2), src, rcv, seconds=2.0))
    assert more_abs < 0.75 * base
    assert bigger > 1.1 * base
    # And the ratios follow Eyring's within 25 %.
    assert more_abs / base == pytest.approx(_eyring(6, 5, 3, 0.4) / _eyring(6, 5, 3, 0.2), rel=0.25)


# ---------------------------------------------------------------- direct sound


def _anechoic():
    return scene.shoebox(40, 40, 40, absorption=1.0)


def test_direct_path_delay_and_inverse_distance():
    room = _anechoic()
    src = (20.0, 20.0, 20.0)
    levels = []
    for d in (2.0, 4.0, 8.0):
        h = _omni(room, src, (20.0 + d, 20.0, 20.0), seconds=0.1, rays=0)
        peak = int(np.argmax(np.abs(h)))
        assert abs(peak - d / C * FS) <= 1.0, (d, peak, d / C * FS)
        levels.append(np.sqrt(np.sum(h.astype(np.float64) ** 2)))
    # amplitude ~ 1/d (air absorption over a few metres is < 1 % at mid bands)
    assert levels[0] / levels[1] == pytest.approx(2.0, rel=0.03)
    assert levels[0] / levels[2] == pytest.approx(4.0, rel=0.05)
    assert levels[0] == pytest.approx(1 / 2.0, rel=0.05)


def _lag_ms(left, right):
    """Lag (ms) of the right ear behind the left, by cross-correlation with parabolic peak."""
    n = len(left)
    xc = np.fft.irfft(np.fft.rfft(right, 2 * n) * np.conj(np.fft.rfft(left, 2 * n)))
    xc = np.concatenate([xc[-n:], xc[:n]])
    k = int(np.argmax(xc))
    a, b, c = xc[k - 1], xc[k], xc[k + 1]
    frac = 0.5 * (a - c) / (a - 2 * b + c)
    return (k - n + frac) / FS * 1000.0


def _high_energy(x, f0=1000.0):
    spec = np.fft.rfft(x.astype(np.float64))
    f = np.fft.rfftfreq(len(x), 1 / FS)
    return float(np.sum(np.abs(spec[f > f0]) ** 2))


def test_source_on_the_left_ear_earlier_and_louder_and_turning_swaps():
    room = _anechoic()
    rcv = (20.0, 20.0, 1.5)
    src = (17.0, 20.0, 1.5)  # facing +y (heading 0), -x is the left
    h0 = acoustics.rir(room, src, rcv, 0.0, seconds=0.1, rays=0)
    lag = _lag_ms(h0[0], h0[1])
    assert 0.6 <= lag <= 0.7, lag
    assert _high_energy(h0[0]) > 2.0 * _high_energy(h0[1])
    hpi = acoustics.rir(room, src, rcv, np.pi, seconds=0.1, rays=0)
    assert _lag_ms(hpi[0], hpi[1]) == pytest.approx(-lag, abs=0.02)
    np.testing.assert_allclose(hpi[0], h0[1], atol=1e-6)
    np.testing.assert_allclose(hpi[1], h0[0], atol=1e-6)
    # Straight ahead: no ITD, equal ears.
    ahead = acoustics.rir(room, (20.0, 23.0, 1.5), rcv, 0.0, seconds=0.1, rays=0)
    assert abs(_lag_ms(ahead[0], ahead[1])) < 0.02
    np.testing.assert_allclose(ahead[0], ahead[1], atol=1e-6)


def test_measured_head_itd_follows_kemar_and_the_sphere_woodworth():
    # The `hrtf` extra: with audio.hrtf = kemar each arrival's ITD comes from the MIT KEMAR
    # set. ITDs measured on rendered RIRs (free field, 3 m, azimuths to the left): the sphere
    # within 20 us of Woodworth's (a/c)(theta + sin theta), the KEMAR head within 20 us of the
    # KEMAR data's own broadband ITD at that azimuth (20 us: a third of a sample at 16 kHz,
    # what the cross-correlation of band-limited ears resolves).
    if importlib.util.find_spec("slab") is None:
        pytest.skip("slab (the hrtf extra) is not installed")
    from savn import hrtf

    dirs, irs, fs = hrtf.kemar_hrirs()
    room = _anechoic()
    rcv = (20.0, 20.0, 1.5)
    kemar = acoustics.AudioSettings(hrtf="kemar")
    report, ok = [], True
    for deg in (30, 45, 60, 90):
        t = np.radians(deg)
        src = (20.0 - 3.0 * np.sin(t), 20.0 + 3.0 * np.cos(t), 1.5)
        sphere = acoustics.rir(room, src, rcv, 0.0, seconds=0.1, rays=0)
        measured = acoustics.rir(room, src, rcv, 0.0, seconds=0.1, rays=0, settings=kemar)
        it_sphere = _lag_ms(sphere[0], sphere[1]) * 1000
        it_kemar = _lag_ms(measured[0], measured[1]) * 1000
        woodworth = 0.0875 / C * (t + np.sin(t)) * 1e6
        i = int(np.argmin(np.abs(dirs[:, 0] - deg) + np.abs(dirs[:, 1])))
        data = hrtf.broadband_itd(irs[i], fs) * 1e6
        ok &= abs(it_sphere - woodworth) <= 20 and abs(it_kemar - data) <= 20
        report.append(
            f"{deg} deg: sphere {it_sphere:.0f} us, Woodworth {woodworth:.0f} us, "
            f"KEMAR head {it_kemar:.0f} us, KEMAR data {data:.0f} us"
        )
    print("\n".join(report))
    assert ok, "; ".join(report)
    # The measured head keeps the level of the sphere's within a few dB straight ahead.
    ahead = (20.0, 23.0, 1.5)
    e = [
        float(np.sum(acoustics.rir(room, ahead, rcv, 0.0, seconds=0.1, rays=0, **k)[0] ** 2))
        for k in ({}, {"settings": kemar})
    ]
    assert abs(10 * np.log10(e[1] / e[0])) < 6, e


# ---------------------------------------------------------------- occlusion and diffraction

DOOR = (3.0, 3.9)  # door in the dividing wall x = 4, from y = 3.0 to 3.9


def _two_rooms(door: bool):
    walls = [
        ((0, 0), (8, 0)),
        ((8, 0), (8, 4)),
        ((8, 4), (0, 4)),
        ((0, 4), (0, 0)),
    ]
    if door:
        walls += [((4, 0), (4, DOOR[0])), ((4, DOOR[1]), (4, 4))]
    doc = {
        "version": 1,
        "id": "two-rooms" if door else "one-room",
        "kind": "custom",
        "ceiling_height": 2.8,
        "ceiling_material": "ceiling_plaster",
        "walls": [
            {"a": list(a), "b": list(b), "height": 2.8, "material": "plaster"} for a, b in walls
        ],
        "openings": [{"a": [4, DOOR[0]], "b": [4, DOOR[1]], "height": 2.1, "material": "wood"}]
        if door
        else [],
        "boxes": [],
        "rooms": [
            {
                "name": "a",
                "kind": "living_room",
                "min": [0, 0],
                "max": [4, 4] if door else [8, 4],
                "floor_material": "wood_floor",
            }
        ]
        + (
            [
                {
                    "name": "b",
                    "kind": "bedroom",
                    "min": [4, 0],
                    "max": [8, 4],
                    "floor_material": "wood_floor",
                }
            ]
            if door
            else []
        ),
    }
    return scene.from_json(json.dumps(doc))


def test_source_behind_a_wall_is_heard_through_the_door():
    src, rcv = (6.0, 1.0, 1.5), (2.0, 1.0, 1.5)
    heading = 1.5 * np.pi  # facing +x: the source straight ahead, the door ahead-left
    walled = _two_rooms(door=True)
    open_room = _two_rooms(door=False)
    h = acoustics.rir(walled, src, rcv, heading, seconds=0.3, ism_order=0, rays=0)
    direct_t = 4.0 / C
    # First significant arrival (-20 dB of the peak) is the diffracted path via the door edge.
    env = np.abs(h).max(axis=0)
    onset = int(np.argmax(env > 0.1 * env.max())) / FS
    edge = np.array([4.0, DOOR[0] + 0.05])
    via = np.linalg.norm(edge - np.array(src[:2])) + np.linalg.norm(edge - np.array(rcv[:2]))
    assert onset > direct_t + 0.003
    assert abs(onset - via / C) < 0.0015, (onset, via / C)
    # Its ITD points to the door (to the left: left ear first), not to the source (ahead).
    w0 = max(int(onset * FS) - 80, 0)
    win = slice(w0, w0 + 240)
    assert _lag_ms(h[0, win], h[1, win]) > 0.2
    ahead = acoustics.rir(open_room, src, rcv, heading, seconds=0.3, ism_order=0, rays=0)
    assert abs(_lag_ms(ahead[0, win], ahead[1, win])) < 0.05
    # Well below the same distance in line of sight.
    e_wall = np.sum(h.astype(np.float64) ** 2)
    e_los = np.sum(ahead.astype(np.float64) ** 2)
    assert 10 * np.log10(e_wall / e_los) < -6.0
    # With the full engine the tail also comes through the door and stays below line of sight.
    full_w = acoustics.rir(walled, src, rcv, heading, seconds=0.3)
    full_o = acoustics.rir(open_room, src, rcv, heading, seconds=0.3)
    assert np.sum(full_w.astype(np.float64) ** 2) < np.sum(full_o.astype(np.float64) ** 2)


# ---------------------------------------------------------------- spectrogram and mixing


def _reference_spectrogram(w):
    from scipy.signal import get_window

    win = np.zeros(512)
    win[56:456] = get_window("hann", 400, fftbins=True)
    out = []
    for ch in np.asarray(w, dtype=np.float64):
        y = np.pad(ch, 256, mode="reflect")
        frames = np.lib.stride_tricks.sliding_window_view(y, 512)[::160]
        mag = np.abs(np.fft.rfft(frames * win, axis=1)).T  # [257, 101]
        pad = np.zeros((260, 104))
        pad[:257, :101] = mag
        pooled = pad.reshape(65, 4, 26, 4).mean(axis=(1, 3))
        out.append(np.log1p(pooled))
    return np.stack(out).astype(np.float32)


def test_spectrogram_matches_numpy_scipy_reference():
    rng = np.random.default_rng(0)
    w = (rng.standard_normal((2, FS)) * 0.3).astype(np.float32)
    w[1, 4000:] *= np.sin(np.arange(12000) / 20).astype(np.float32)
    got = acoustics.spectrogram(w)
    assert got.shape == (2, 65, 26) and got.dtype == np.float32
    np.testing.assert_allclose(got, _reference_spectrogram(w), rtol=1e-4, atol=2e-5)


def _clips(n, seed=1):
    rng = np.random.default_rng(seed)
    t = np.arange(FS) / FS
    return np.stack(
        [
            (0.3 * rng.standard_normal(FS) * np.sin(2 * np.pi * (3 + i) * t)).astype(np.float32)
            for i in range(n)
        ]
    )


def test_mixing_is_linear():
    room = scene.shoebox(6, 5, 3, absorption=0.3)
    srcs = np.array([[1.0, 1.0, 1.5], [5.0, 4.0, 1.5]])
    clips = _clips(2)
    rcv = (3.0, 2.5, 1.5)
    both = acoustics.mix(room, srcs, clips, rcv, 0.3)
    a = acoustics.mix(room, srcs[:1], clips[:1], rcv, 0.3)
    b = acoustics.mix(room, srcs[1:], clips[1:], rcv, 0.3)
    assert both.shape == (2, FS)
    np.testing.assert_allclose(both, 0.5 * (a + b), atol=1e-5 * np.abs(both).max())
    # And each single render is the clip convolved with the RIR, first second kept.
    from scipy.signal import fftconvolve

    h = acoustics.rir(room, srcs[0], rcv, 0.3)
    ref = np.stack([fftconvolve(clips[0], h[e])[:FS] for e in range(2)])
    np.testing.assert_allclose(a, ref, atol=1e-4 * np.abs(ref).max())


def test_repeated_calls_on_one_scene_object_are_bit_identical():
    # Issue 36: a Scene object keeps its acoustic state (geometry, wall visibility, ray-tracer
    # cells) and the process its band kernels and tail noise between calls. The RIRs and
    # mixtures of repeated calls, with other settings, receivers and scenes in between, equal
    # the first call's and those of a fresh Scene object of the same room bit for bit.
    room = scene.generate("apartment", seed=2)
    pos = room.graph()["positions"]
    src, rcv = (*pos[0], 1.5), (*pos[len(pos) // 2], 1.5)
    settings = [
        acoustics.AudioSettings(),
        acoustics.AudioSettings(rays=200, receiver_radius=0.3, seed=4),
        acoustics.AudioSettings(rays=0, rir_seconds=0.5),
    ]
    clips = _clips(2)
    srcs = np.array([src, (*pos[1], 1.5)])

    def calls(sc):
        out = [acoustics.rir(sc, src, rcv, 0.4, settings=s) for s in settings]
        out.append(acoustics.rir(sc, src, rcv, 0.0, binaural=False, settings=settings[1]))
        out.append(acoustics.mix(sc, srcs, clips, rcv, 1.0))
        return out

    first = calls(room)
    shoebox = scene.shoebox(6, 5, 3, absorption=0.2)
    for s in settings:
        acoustics.rir(shoebox, (2.0, 1.5, 1.5), (4.5, 3.5, 1.2), settings=s)
        acoustics.rir(room, src, (*pos[-1], 1.2), settings=s)
    again = calls(room)
    fresh = calls(scene.from_json(room.to_json()))
    for i, (a, b, c) in enumerate(zip(first, again, fresh, strict=True)):
        assert a.dtype == np.float32 and np.abs(a).max() > 0, i
        assert a.tobytes() == b.tobytes(), f"call {i}: a repeated call differs"
        assert a.tobytes() == c.tobytes(), f"call {i}: a fresh Scene object differs"
    # The settings matter (the caches are keyed by them): the seeds' RIRs differ.
    assert first[0].tobytes() != first[1].tobytes()


def test_renderer_is_deterministic_across_threads_and_respects_budget():
    room = scene.generate("apartment", seed=3)
    n_nodes = room.graph()["positions"].shape[0]
    clips = _clips(3)
    rng = np.random.default_rng(2)
    n = 6
    args = dict(
        scene=np.zeros(n, np.uint32),
        receiver=rng.integers(0, n_nodes, n).astype(np.uint32),
        heading=rng.integers(0, 4, n).astype(np.uint8),
        source_nodes=rng.integers(0, n_nodes, (n, 2)).astype(np.uint32),
        clip_ids=rng.integers(0, 3, (n, 2)).astype(np.uint32),
        target=np.zeros(n, np.uint32),
    )
    cfg = json.dumps({"rays": 500, "cache_bytes": 3_000_000})
    r1 = acoustics.AudioRenderer([room], clips, cfg, num_threads=1)
    r2 = acoustics.AudioRenderer([room], clips, cfg, num_threads=2)
    a = r1.render(**args)
    b = r2.render(**args)
    assert a.shape == (n * 2 * 65 * 26,)
    assert np.array_equal(a, b)
    assert np.all(np.isfinite(a)) and a.max() > 0
    # Again through a warm cache: bit-identical.
    assert np.array_equal(r1.render(**args), a)
    st = r1.cache_stats()
    assert st["peak_bytes"] <= st["budget_bytes"] == 3_000_000
    assert st["hits"] > 0
    # What fills the budget, per kind of value: the kinds add up to the totals.
    kinds = ("trace", "pair", "rir_spectrum", "clip_spectrum", "observation")
    assert sum(st[f"{k}_entries"] for k in kinds) == st["entries"]
    assert sum(st[f"{k}_bytes"] for k in kinds) == st["used_bytes"]
    assert st["rir_spectrum_entries"] > 0 and st["clip_spectrum_entries"] > 0
    # The target-only render differs from the mixture.
    t = r1.render(**args, output="audio_target")
    assert not np.array_equal(t, a)


# ---------------------------------------------------------------- bad input


def test_bad_input_raises_named_errors():
    room = scene.shoebox(6, 5, 3)
    with pytest.raises(savn.SavnError, match="source_xyz"):
        acoustics.rir(room, (7.0, 1.0, 1.5), (2.0, 2.0, 1.5))
    with pytest.raises(savn.SavnError, match="receiver_xyz"):
        acoustics.rir(room, (1.0, 1.0, 1.5), (2.0, 2.0, 9.0))
    with pytest.raises(savn.AudioError, match="clips"):
        acoustics.mix(room, [[1, 1, 1.5]], np.zeros((1, 8000), np.float32), (3, 3, 1.5))
    bad = np.zeros((1, FS), np.float32)
    bad[0, 10] = np.nan
    with pytest.raises(savn.AudioError, match="clips"):
        acoustics.mix(room, [[1, 1, 1.5]], bad, (3, 3, 1.5))
    with pytest.raises(savn.AudioError, match="sample_rate"):
        acoustics.mix(
            room, [[1, 1, 1.5]], np.zeros((1, FS), np.float32), (3, 3, 1.5), sample_rate=44100
        )
    with pytest.raises(savn.AudioError, match="waveform"):
        acoustics.spectrogram(np.zeros((2, 100), np.float32))
    with pytest.raises(savn.AudioError, match="waveform"):
        acoustics.spectrogram(np.full((2, FS), np.nan, np.float32))
    with pytest.raises(savn.ConfigError, match="audio.cache_bytes"):
        acoustics.AudioRenderer([room], _clips(1), json.dumps({"cache_bytes": 0}))
    r = acoustics.AudioRenderer([room], _clips(1))
    with pytest.raises(savn.SavnError, match="source_node"):
        r.rir(0, 10**6, 0, 0)
    with pytest.raises(savn.SavnError, match="receiver"):
        r.render(
            scene=np.zeros(1, np.uint32),
            receiver=np.array([10**6], np.uint32),
            heading=np.zeros(1, np.uint8),
            source_nodes=np.zeros((1, 1), np.uint32),
            clip_ids=np.zeros((1, 1), np.uint32),
            target=np.zeros(1, np.uint32),
        )


# ---------------------------------------------------------------- commands


def _run_audio_command(argv):
    import argparse

    from savn.cli import GROUPS
    from savn.commands import audio as cmd

    parser = argparse.ArgumentParser(prog="savn")
    top = parser.add_subparsers(dest="command")
    groups = {"top": top}
    for g in GROUPS:
        groups[g] = top.add_parser(g).add_subparsers(dest=f"{g}_command")
    cmd.register(groups)
    args = parser.parse_args(argv)
    return args.func(args)


def test_viz_field_and_listen_write_files(tmp_path):
    import soundfile

    png = tmp_path / "field.png"
    assert _run_audio_command(["viz", "field", "--rays", "500", "--out", str(png)]) == 0
    assert png.stat().st_size > 10_000
    wav = tmp_path / "path.wav"
    assert _run_audio_command(["listen", "--steps", "3", "--out", str(wav)]) == 0
    audio, fs = soundfile.read(wav)
    assert fs == FS and audio.shape == (3 * FS, 2)
    assert np.abs(audio).max() > 0.1
    # The two ears differ (binaural), but are the same sound: correlated once aligned within
    # the largest interaural delay (+-1 ms; the head is ~0.66 ms wide), not identical.
    left, right = audio[:, 0], audio[:, 1]
    lag = int(0.001 * FS)
    best = max(
        np.corrcoef(
            left[max(k, 0) : len(left) + min(k, 0)], right[max(-k, 0) : len(right) + min(-k, 0)]
        )[0, 1]
        for k in range(-lag, lag + 1)
    )
    assert 0.1 < best and np.corrcoef(left, right)[0, 1] < 0.999
