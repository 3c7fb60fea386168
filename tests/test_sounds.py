"""Sound banks: resampler, ESC-50 preparation, splits, the synthetic bank, errors, CLI."""

from __future__ import annotations

import csv
import functools
import hashlib
import http.server
import importlib.util
import io
import os
import shutil
import subprocess
import threading
import zipfile
from pathlib import Path

import numpy as np
import pytest
import savn
import soundfile as sf
from savn import cli, sounds

REPO = Path(__file__).resolve().parents[1]


def _data_root() -> Path | None:
    cands = []
    if os.environ.get("SAVN_ESC50_DIR"):
        cands.append(Path(os.environ["SAVN_ESC50_DIR"]))
    cands.append(REPO / ".." / "shared" / "data")
    # A clone of a local checkout (CI clones main into a new folder): beside its origin.
    try:
        origin = subprocess.run(
            ["git", "-C", str(REPO), "config", "--get", "remote.origin.url"],
            capture_output=True,
            text=True,
            timeout=10,
        ).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        origin = ""
    if origin and Path(origin).is_dir():
        cands.append(Path(origin) / ".." / "shared" / "data")
    for c in cands:
        if (c / "esc50-16k" / "meta.csv").is_file() and (c / "esc50" / "meta.csv").is_file():
            return c.resolve()
    return None


DATA = _data_root()
ON_CI = os.environ.get("CI", "").lower() == "true"


@pytest.fixture(scope="module")
def data_root() -> Path:
    if DATA is None:
        msg = "ESC-50 data not found (set SAVN_ESC50_DIR to the folder holding esc50-16k/, esc50/)"
        if ON_CI:
            pytest.fail(msg + " -- required when CI=true")
        pytest.skip(msg)
    return DATA


@pytest.fixture(scope="module")
def bank16(data_root, tmp_path_factory) -> sounds.Bank:
    out = tmp_path_factory.mktemp("banks") / "esc50-16k"
    sounds.prepare_esc50(data_root / "esc50-16k", out, progress=False)
    return sounds.load_bank(out)


@pytest.fixture(scope="module")
def bank44(data_root) -> sounds.Bank:
    return sounds.prepare_esc50(data_root / "esc50", None, progress=False)


@pytest.fixture(scope="module")
def synth() -> sounds.Bank:
    return sounds.synth_bank(seed=0)


# ---------------------------------------------------------------------------------------------
# resampler
# ---------------------------------------------------------------------------------------------


def _tone(f, sr=44100, seconds=1.0, amp=0.5):
    return amp * np.sin(2 * np.pi * f * np.arange(int(sr * seconds)) / sr)


def _band_power(y, sr, lo, hi):
    """Power of y between lo and hi Hz (Hann-windowed periodogram, edges trimmed)."""
    y = y[len(y) // 10 : -len(y) // 10]
    spec = np.abs(np.fft.rfft(y * np.hanning(len(y)))) ** 2
    f = np.fft.rfftfreq(len(y), 1 / sr)
    return spec[(f >= lo) & (f < hi)].sum()


def _naive(x, sr_in, sr_out):
    """Linear interpolation: the resampler the checks below must reject."""
    t = np.arange(int(len(x) * sr_out / sr_in)) * sr_in / sr_out
    return np.interp(t, np.arange(len(x)), x)


def test_resampler_matches_resample_poly():
    scipy_signal = pytest.importorskip("scipy.signal")
    x = np.random.default_rng(0).standard_normal(44100)
    for sr_in, (up, down) in [(44100, (160, 441)), (48000, (1, 3)), (22050, (320, 441))]:
        y = sounds.resample(x[: sr_in // 2], sr_in)
        np.testing.assert_allclose(
            y, scipy_signal.resample_poly(x[: sr_in // 2], up, down), atol=1e-12
        )


def test_resampler_keeps_1khz_frequency_and_amplitude():
    y = sounds.resample(_tone(1000.0), 44100)
    assert len(y) == 16000
    mid = y[2000:-2000]
    spec = np.abs(np.fft.rfft(mid * np.hanning(len(mid))))
    peak = np.fft.rfftfreq(len(mid), 1 / 16000)[np.argmax(spec)]
    assert abs(peak - 1000.0) <= 16000 / len(mid)
    assert np.sqrt(2 * np.mean(mid**2)) == pytest.approx(0.5, rel=5e-3)  # measured +0.11 %


@pytest.mark.parametrize("resampler", ["savn", "naive"])
def test_resampler_no_alias_of_7_9khz_and_removes_10khz(resampler):
    rs = sounds.resample if resampler == "savn" else _naive
    x79, x10 = _tone(7900.0), _tone(10000.0)
    y79, y10 = rs(x79, 44100, 16000), rs(x10, 44100, 16000)
    ref = _band_power(sounds.resample(_tone(1000.0), 44100), 16000, 0, 8000)  # a passed tone
    alias_79 = _band_power(y79, 16000, 0, 7000) / ref
    left_10 = _band_power(y10, 16000, 0, 8000) / ref
    kept_79 = _band_power(y79, 16000, 7800, 8000) / ref
    # measured (savn): alias -88.6 dB, 10 kHz left -57.3 dB, 7.9 kHz kept at -4.9 dB
    # measured (linear interpolation): alias -26.2 dB, 10 kHz left -1.5 dB
    if resampler == "savn":
        assert alias_79 < 1e-6  # nothing (< -60 dB) of the 7.9 kHz tone below 7 kHz
        assert left_10 < 1e-5  # the 10 kHz tone (above the new Nyquist) is gone (< -50 dB)
        assert kept_79 > 0.1  # and 7.9 kHz itself is passed (transition band: -4.9 dB)
    else:  # the checks can fail: linear interpolation aliases both tones into the band
        assert alias_79 > 1e-3 and left_10 > 1e-3


# ---------------------------------------------------------------------------------------------
# window rule
# ---------------------------------------------------------------------------------------------


def test_select_window_picks_the_loud_second_and_meets_the_average():
    rng = np.random.default_rng(1)
    x = 0.01 * rng.standard_normal(5 * 16000)
    x[int(2.3 * 16000) : int(2.9 * 16000)] += rng.standard_normal(int(0.6 * 16000))
    start, ratio = sounds.select_window(x)
    assert 1.9 * 16000 <= start <= 2.3 * 16000  # the window holds the whole burst
    assert start % 800 == 0  # 50 ms hop
    assert ratio >= 1.0
    # ties go to the earliest window
    assert sounds.select_window(np.ones(3 * 16000))[0] == 0


def test_window_rule_unreachable_for_odd_lengths_warns(tmp_path):
    """1.5 s with sound only in the first and last 0.25 s: every 1 s window holds half the
    energy (mean square 0.5 E) while the clip average is E / 1.5; the rule cannot be met, the
    best window is kept and the file is named in a warning."""
    src = _fake_esc50(tmp_path / "src", n_per_class=1, classes=["clock_tick"], sr=16000)
    x = np.zeros(24000)
    x[:4000] = x[-4000:] = 0.1
    sf.write(src / "audio" / "1-1000-A-0.wav", x, 16000)
    with pytest.warns(UserWarning, match="1-1000-A-0.wav: no 1 s window reaches"):
        bank = sounds.prepare_esc50(src, None, classes=["clock_tick"], progress=False)
    assert bank.meta[0]["energy_ratio"] == pytest.approx(0.75)


# ---------------------------------------------------------------------------------------------
# prepared ESC-50 banks
# ---------------------------------------------------------------------------------------------


def _check_bank(bank, n):
    assert len(bank) == n
    assert bank.clips.shape == (n, 16000) and bank.clips.dtype == np.float32
    assert bank.sample_rate == 16000 and bank.classes == list(sounds.CLASSES)
    e = np.sum(bank.clips.astype(np.float64) ** 2, axis=1)
    assert np.max(np.abs(e / e.mean() - 1)) < 1e-4
    before = np.array([m["energy_before"] for m in bank.meta])
    assert e.mean() == pytest.approx(before.mean(), rel=1e-5)  # the mean of the raw chunks
    assert min(m["energy_ratio"] for m in bank.meta) >= 1.0
    for cid, c in enumerate(sounds.CLASSES):
        assert all(bank.meta[i]["class"] == c for i in np.flatnonzero(bank.class_ids == cid))


def test_esc50_16k_bank(bank16, data_root):
    _check_bank(bank16, 400)
    assert np.bincount(bank16.class_ids).tolist() == [40] * 10
    # recompute the window rule from the files for every clip: the chunk is the file's samples
    # at offset_s (times the normalisation gain) and its energy is >= the clip average
    for i, m in enumerate(bank16.meta):
        x, sr = sf.read(data_root / "esc50-16k" / "audio" / m["source_file"], dtype="float64")
        assert sr == 16000 and len(x) == 80000
        s = round(m["offset_s"] * 16000)
        w = x[s : s + 16000]
        assert np.mean(w**2) >= np.mean(x**2)
        gain = np.sqrt(np.sum(bank16.clips[i].astype(np.float64) ** 2) / np.sum(w**2))
        np.testing.assert_allclose(bank16.clips[i], w * gain, atol=1e-6)


def test_esc50_44k_bank_and_agreement_with_16k_copy(bank44, bank16, data_root):
    _check_bank(bank44, 83)
    assert {m["source_sample_rate"] for m in bank44.meta} == {44100}
    by_id = {m["id"]: i for i, m in enumerate(bank16.meta)}
    cors, same = [], 0
    for i, m in enumerate(bank44.meta):
        j = by_id[m["id"]]
        same += m["offset_s"] == bank16.meta[j]["offset_s"]
        cors.append(np.corrcoef(bank44.clips[i], bank16.clips[j])[0, 1])
    cors = np.array(cors)
    # measured: all 83 pick the same window; correlation min 0.9937, median 0.99985
    assert same == 83
    assert cors.min() > 0.98, (cors.min(), bank44.meta[int(np.argmin(cors))]["id"])


def test_discard_list_and_zip_source(data_root, tmp_path):
    # an official-archive-like zip: ESC-50-master/meta/esc50.csv + ESC-50-master/audio/*.wav
    zpath = _make_zip(data_root / "esc50", tmp_path / "ESC-50-master.zip", per_class=2)
    ids = _zip_ids(zpath)
    disc = tmp_path / "discard.txt"
    disc.write_text(f"# judged uninformative\n{ids[0]}\n{ids[1]}.wav\n9-999-Z-99\n")
    bank = sounds.prepare_esc50(zpath, tmp_path / "bank", discard=disc, progress=False)
    assert len(bank) == 20 - 2
    assert {m["id"] for m in bank.meta}.isdisjoint(ids[:2])
    assert bank.info["discarded"] == sorted(ids[:2])
    assert bank.info["discard_missing"] == ["9-999-Z-99"]


# ---------------------------------------------------------------------------------------------
# splits
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("which", ["synth", "esc50"])
def test_splits(which, synth, request):
    bank = synth if which == "synth" else request.getfixturevalue("bank16")
    parts = {s: bank.split_indices("unheard", s) for s in sounds.SPLITS}
    for a in sounds.SPLITS:
        for b in sounds.SPLITS:
            if a < b:
                assert np.intersect1d(parts[a], parts[b]).size == 0
    assert np.sort(np.concatenate(list(parts.values()))).tolist() == list(range(len(bank)))
    for cid in range(10):
        counts = [int(np.sum(bank.class_ids[parts[s]] == cid)) for s in sounds.SPLITS]
        assert counts == [32, 4, 4]
    for s in sounds.SPLITS:
        assert bank.split_indices("heard", s).tolist() == list(range(len(bank)))
    # seeded: same seed, same split; another seed, another split
    again = sounds.unheard_splits(bank.class_ids, 0)
    assert again == [m["split"] for m in bank.meta]
    assert sounds.unheard_splits(bank.class_ids, 1) != again
    with pytest.raises(ValueError, match="split kind"):
        bank.split_indices("seen", "train")


def test_small_class_splits():
    ids = np.repeat(np.arange(3), [8, 10, 9])
    sp = np.array(sounds.unheard_splits(ids, 0))
    for cid, n in enumerate([8, 10, 9]):
        got = [int(np.sum(sp[ids == cid] == s)) for s in sounds.SPLITS]
        assert sum(got) == n and got[1] >= 1 and got[2] >= 1
    assert [int(np.sum(sp[ids == 1] == s)) for s in sounds.SPLITS] == [8, 1, 1]


# ---------------------------------------------------------------------------------------------
# synthetic bank
# ---------------------------------------------------------------------------------------------


def test_synth_bank_shape_determinism_distinct(synth):
    assert len(synth) == 400 and synth.clips.dtype == np.float32
    assert np.bincount(synth.class_ids).tolist() == [40] * 10
    assert np.all(np.isfinite(synth.clips))
    rms = np.sqrt(np.mean(synth.clips.astype(np.float64) ** 2, axis=1))
    np.testing.assert_allclose(rms, sounds.SYNTH_RMS, rtol=1e-4)
    again = sounds.synth_bank(seed=0, per_class=5)
    np.testing.assert_array_equal(again.clips[:5], synth.clips[:5])  # instance-wise seeding
    other = sounds.synth_bank(seed=1, per_class=5)
    assert not np.allclose(other.clips[:5], synth.clips[:5])
    # distinct instances: no two clips of a class are (nearly) the same waveform or spectrum
    spec = np.log(_mean_power_spectra(synth.clips) + 1e-10)
    for cid in range(10):
        x = synth.clips[synth.class_ids == cid].astype(np.float64)
        x /= np.linalg.norm(x, axis=1, keepdims=True)
        c = np.abs(x @ x.T)
        np.fill_diagonal(c, 0)
        assert c.max() < 0.9  # measured max 0.26 (can_opening)
        s = spec[synth.class_ids == cid]
        d = np.linalg.norm(s[:, None] - s[None], axis=-1) + np.eye(len(s)) * 1e9
        assert d.min() > 0.5  # measured min 1.16 (vacuum_cleaner); duplicates give 0


def test_synth_bank_is_fast():
    import time

    # CPU seconds of this process (all its threads), not wall time: a busy machine slows
    # the wall clock, not the work.
    t = time.process_time()
    sounds.synth_bank(seed=3)
    assert time.process_time() - t < 10.0  # measured about 1 s on one shared core


def _mean_power_spectra(clips, n_fft=512, hop=256, bands=64):
    frames = np.lib.stride_tricks.sliding_window_view(clips.astype(np.float64), n_fft, axis=1)
    frames = frames[:, ::hop] * np.hanning(n_fft)
    p = np.mean(np.abs(np.fft.rfft(frames, axis=-1)) ** 2, axis=1)  # [N, 257]
    return p[:, 1:].reshape(len(clips), bands, -1).mean(-1)


def test_synth_classes_separable_by_mean_log_spectrum(synth):
    """Logistic regression on the mean log power spectrum (64 bands), trained on the unheard
    train split (32 per class) and scored on the held-out val + test instances (8 per class,
    80 in all). Chance is 0.10; measured accuracy 1.00 (seed 0), 0.9875 (seed 1), 0.9625
    (seed 2). The threshold 0.85
    leaves room for synthesis changes while any real confusion of two classes (8 of 80) or
    a classifier at chance (P(>= 68 of 80 | p = 0.1) < 1e-50) fails it."""
    pytest.importorskip("sklearn")
    from sklearn.linear_model import LogisticRegression
    from sklearn.pipeline import make_pipeline
    from sklearn.preprocessing import StandardScaler

    for bank in (synth, sounds.synth_bank(seed=1)):
        feats = np.log(_mean_power_spectra(bank.clips) + 1e-10)
        tr = bank.split_indices("unheard", "train")
        te = np.concatenate([bank.split_indices("unheard", s) for s in ("val", "test")])
        clf = make_pipeline(StandardScaler(), LogisticRegression(C=1.0, max_iter=2000))
        clf.fit(feats[tr], bank.class_ids[tr])
        acc = float(np.mean(clf.predict(feats[te]) == bank.class_ids[te]))
        assert acc >= 0.85, acc


def test_bank_round_trip_and_get_bank(synth, tmp_path):
    synth.save(tmp_path / "b")
    for p in (tmp_path / "b", tmp_path / "b" / "bank.json", tmp_path / "b" / "bank.npz"):
        got = sounds.load_bank(p)
        np.testing.assert_array_equal(got.clips, synth.clips)
        assert got.meta == synth.meta and got.classes == synth.classes and got.name == "synth"
    assert sounds.get_bank("synth").clips.shape == (400, 16000)
    assert len(sounds.get_bank(str(tmp_path / "b"))) == 400
    assert len(sounds.get_bank("esc50", tmp_path / "b")) == 400
    with pytest.raises(FileNotFoundError, match="savn data esc50"):
        sounds.get_bank("esc50", tmp_path / "nothing")


# ---------------------------------------------------------------------------------------------
# bad input
# ---------------------------------------------------------------------------------------------


def _fake_esc50(root: Path, n_per_class=2, classes=sounds.CLASSES, sr=44100, seconds=5.0):
    """A tiny ESC-50-shaped folder of random-noise WAVs (meta.csv + audio/)."""
    (root / "audio").mkdir(parents=True)
    rng = np.random.default_rng(0)
    rows = []
    for cid, c in enumerate(classes):
        for k in range(n_per_class):
            name = f"1-{1000 + 10 * cid + k}-A-{cid}.wav"
            sf.write(root / "audio" / name, 0.1 * rng.standard_normal(int(sr * seconds)), sr)
            rows.append({"filename": name, "fold": 1, "target": cid, "category": c})
    with open(root / "meta.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=["filename", "fold", "target", "category"])
        w.writeheader()
        w.writerows(rows)
    return root


def test_bad_inputs_name_the_file(tmp_path):
    with pytest.raises(FileNotFoundError, match="nowhere"):
        sounds.prepare_esc50(tmp_path / "nowhere", tmp_path / "o", progress=False)
    (tmp_path / "empty").mkdir()
    with pytest.raises(savn.DatasetError, match="meta"):
        sounds.prepare_esc50(tmp_path / "empty", tmp_path / "o", progress=False)

    src = _fake_esc50(tmp_path / "src", sr=16000, seconds=2.0)
    with pytest.raises(savn.DatasetError, match="fridge_humming"):
        sounds.prepare_esc50(src, None, classes=["clock_tick", "fridge_humming"], progress=False)

    bad = src / "audio" / "1-1020-A-2.wav"  # can_opening
    orig = bad.read_bytes()
    bad.write_bytes(b"RIFF\x00\x00garbage" * 10)
    with pytest.raises(savn.AudioError, match="1-1020-A-2.wav.*cannot decode"):
        sounds.prepare_esc50(src, None, progress=False)

    sf.write(bad, np.zeros(8000) + 0.1, 44100)
    with pytest.raises(savn.AudioError, match=r"1-1020-A-2.wav.*0\.181 s; expected at least 1 s"):
        sounds.prepare_esc50(src, None, progress=False)

    sf.write(bad, 0.1 * np.ones(8000 * 5), 8000)
    with pytest.raises(savn.AudioError, match="1-1020-A-2.wav: sample rate 8000 Hz"):
        sounds.prepare_esc50(src, None, progress=False)

    sf.write(bad, np.zeros(44100 * 5), 44100)
    with pytest.raises(savn.AudioError, match="1-1020-A-2.wav: silent"):
        sounds.prepare_esc50(src, None, progress=False)

    bad.unlink()
    with pytest.raises(FileNotFoundError, match="1-1020-A-2.wav"):
        sounds.prepare_esc50(src, None, progress=False)

    bad.write_bytes(orig)
    assert len(sounds.prepare_esc50(src, None, progress=False)) == 20
    for e in (savn.AudioError, savn.DatasetError):
        assert issubclass(e, ValueError)


def test_failed_preparation_keeps_the_old_bank(tmp_path):
    src = _fake_esc50(tmp_path / "src", sr=22050, seconds=2.0)
    out = tmp_path / "bank"
    first = sounds.prepare_esc50(src, out, progress=False)
    before = sorted(p.name for p in tmp_path.iterdir())
    (src / "audio" / "1-1091-A-9.wav").write_bytes(b"not audio")  # the last clip read
    with pytest.raises(savn.AudioError, match="1-1091-A-9.wav"):
        sounds.prepare_esc50(src, out, progress=False)
    assert sorted(p.name for p in tmp_path.iterdir()) == before  # no temp folder left behind
    np.testing.assert_array_equal(sounds.load_bank(out).clips, first.clips)
    # a failure while writing (after the temp folder exists) leaves no trace either
    (tmp_path / "fresh").mkdir()
    with pytest.raises(TypeError):
        sounds.Bank(first.clips, first.class_ids, meta=[{"x": object()}] * len(first)).save(
            tmp_path / "fresh" / "b"
        )
    assert list((tmp_path / "fresh").iterdir()) == []
    # a folder that is not a bank is never replaced
    (tmp_path / "mine").mkdir()
    (tmp_path / "mine" / "notes.txt").write_text("keep me")
    with pytest.raises(ValueError, match="refusing"):
        first.save(tmp_path / "mine")


def _dead_pid() -> int:
    p = subprocess.Popen(["true"])
    p.wait()
    return p.pid


def test_save_refuses_a_bank_folder_with_user_files_unless_forced(tmp_path, synth):
    out = tmp_path / "bank"
    synth.save(out)
    (out / "my_notes.txt").write_text("keep me")
    with pytest.raises(savn.SavnError, match=r"my_notes.txt.*refusing"):
        synth.save(out)
    assert (out / "my_notes.txt").read_text() == "keep me"
    src = _fake_esc50(tmp_path / "src", n_per_class=1, sr=16000, seconds=1.5)
    with pytest.raises(savn.SavnError, match="my_notes.txt"):  # refused before any work
        sounds.prepare_esc50(src, out, progress=False)
    (tmp_path / "other").mkdir()
    (tmp_path / "other" / "bank.json").write_text('{"format": "something-else"}')
    with pytest.raises(savn.SavnError, match="not a savn sound bank"):
        synth.save(tmp_path / "other")
    synth.save(out, force=True)
    assert sorted(p.name for p in out.iterdir()) == sorted(sounds.bank.BANK_FILES)
    assert rc_of(["data", "synth", "--out", str(tmp_path / "other"), "--per-class", "3"]) == 1
    cmd = ["data", "synth", "--out", str(tmp_path / "other"), "--per-class", "3", "--force"]
    assert rc_of(cmd) == 0
    assert len(sounds.load_bank(tmp_path / "other")) == 30


def rc_of(argv) -> int:
    return cli.main(argv)


def test_save_replaces_by_exchange_and_never_leaves_out_missing(tmp_path, synth, monkeypatch):
    out = tmp_path / "bank"
    small = sounds.synth_bank(seed=1, per_class=3)
    small.save(out)
    synth.save(out)  # exchange path: new bank in place, nothing left beside it
    assert len(sounds.load_bank(out)) == len(synth)
    assert [p.name for p in tmp_path.iterdir()] == ["bank"]

    # Without RENAME_EXCHANGE: an interrupt right after the old bank was moved aside must
    # put it back (before: `out` missing, the old bank hidden in .bank.old-PID).
    monkeypatch.setattr(sounds.bank, "_exchange", lambda a, b: False)
    real_rename = os.rename
    calls = []

    def rename(a, b):
        calls.append((Path(a).name, Path(b).name))
        if len(calls) == 2:  # the new bank's rename into place
            raise KeyboardInterrupt
        real_rename(a, b)

    monkeypatch.setattr(sounds.bank.os, "rename", rename)
    with pytest.raises(KeyboardInterrupt):
        small.save(out)
    monkeypatch.setattr(sounds.bank.os, "rename", real_rename)
    assert len(sounds.load_bank(out)) == len(synth)  # the old bank, intact
    assert [p.name for p in tmp_path.iterdir()] == ["bank"]
    small.save(out)  # the fallback path itself works
    assert len(sounds.load_bank(out)) == len(small)


def test_save_cleans_what_killed_runs_left(tmp_path, synth):
    out = tmp_path / "bank"
    dead = _dead_pid()
    # A save killed mid-swap: the old bank aside, `out` missing, a half-written temp folder.
    synth.save(tmp_path / f".bank.old-{dead}")
    (tmp_path / f".bank.tmp-{dead}-abc123").mkdir()
    (tmp_path / f".bank.tmp-{dead}-abc123" / "bank.npz").write_bytes(b"x" * 1000)
    alive = tmp_path / f".bank.tmp-{os.getpid()}-live"  # a save in progress: left alone
    alive.mkdir()
    done = sounds.clean_stale(out)
    assert len(done) == 2
    assert len(sounds.load_bank(out)) == len(synth)  # restored from .old
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(["bank", alive.name])
    (tmp_path / f".bank.tmp-{dead}-zzz").mkdir()
    sounds.synth_bank(seed=1, per_class=3).save(out)  # save cleans first
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(["bank", alive.name])


def test_corrupt_source_samples_are_errors_naming_the_file(tmp_path):
    src = _fake_esc50(tmp_path / "src", n_per_class=1, sr=16000, seconds=1.5)
    bad = src / "audio" / "1-1020-A-2.wav"
    x = 0.1 * np.ones(24000)
    x[5000] = np.nan
    sf.write(bad, x, 16000, subtype="FLOAT")
    with pytest.raises(savn.AudioError, match=r"1-1020-A-2.wav: sample 5000 .*nan.*finite"):
        sounds.prepare_esc50(src, tmp_path / "o", progress=False)
    x[5000] = np.inf
    sf.write(bad, x, 16000, subtype="FLOAT")
    with pytest.raises(savn.AudioError, match=r"1-1020-A-2.wav: sample 5000"):
        sounds.prepare_esc50(src, None, progress=False)
    x[5000] = 1e30
    sf.write(bad, x, 16000, subtype="FLOAT")
    with pytest.raises(savn.AudioError, match=r"1-1020-A-2.wav: sample 5000 has amplitude 1e\+30"):
        sounds.prepare_esc50(src, None, progress=False)
    assert not (tmp_path / "o").exists()
    clips = np.zeros((2, sounds.CLIP_SAMPLES), dtype=np.float32)
    clips[1, 7] = np.nan
    with pytest.raises(savn.DatasetError, match="clip 1 has NaN"):
        sounds.Bank(clips, [0, 1])


def test_duplicate_meta_rows_are_errors_naming_the_row(tmp_path):
    src = _fake_esc50(tmp_path / "src", n_per_class=1, sr=16000, seconds=1.5)
    lines = (src / "meta.csv").read_text().splitlines()
    (src / "meta.csv").write_text("\n".join([*lines, lines[3]]) + "\n")
    with pytest.raises(savn.DatasetError, match=r"meta.csv: row 12 lists clip '1-1020-A-2'.*row 4"):
        sounds.prepare_esc50(src, None, progress=False)


def test_load_bank_errors(tmp_path, synth):
    with pytest.raises(FileNotFoundError, match="bank.json"):
        sounds.load_bank(tmp_path)
    synth.save(tmp_path / "b")
    (tmp_path / "b" / "bank.json").write_text("{not json")
    with pytest.raises(savn.DatasetError, match="bank.json: not valid JSON"):
        sounds.load_bank(tmp_path / "b")


# ---------------------------------------------------------------------------------------------
# download (loopback HTTP server)
# ---------------------------------------------------------------------------------------------


def _make_zip(src_dir: Path, zpath: Path, per_class=1) -> Path:
    """An official-layout archive (ESC-50-master/meta/esc50.csv, audio/*.wav) from FLACs."""
    with open(src_dir / "meta.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    keep, seen = [], {}
    for r in rows:
        if seen.get(r["category"], 0) < per_class:
            seen[r["category"]] = seen.get(r["category"], 0) + 1
            keep.append(r)
    with zipfile.ZipFile(zpath, "w") as z:
        buf = io.StringIO()
        w = csv.DictWriter(buf, fieldnames=list(rows[0]), lineterminator="\n")
        w.writeheader()
        w.writerows(keep)
        z.writestr("ESC-50-master/meta/esc50.csv", buf.getvalue())
        z.writestr("ESC-50-master/README.md", "test archive")
        for r in keep:
            x, sr = sf.read(src_dir / "audio" / (Path(r["filename"]).stem + ".flac"))
            b = io.BytesIO()
            sf.write(b, x, sr, format="WAV", subtype="PCM_16")
            z.writestr(f"ESC-50-master/audio/{r['filename']}", b.getvalue())
    return zpath


def _zip_ids(zpath):
    with zipfile.ZipFile(zpath) as z:
        rows = list(csv.DictReader(io.StringIO(z.read("ESC-50-master/meta/esc50.csv").decode())))
    return [Path(r["filename"]).stem for r in rows]


@pytest.fixture
def http_dir(tmp_path):
    served = tmp_path / "www"
    served.mkdir()
    handler = functools.partial(_QuietHandler, directory=str(served))
    srv = http.server.ThreadingHTTPServer(("127.0.0.1", 0), handler)
    th = threading.Thread(target=srv.serve_forever, daemon=True)
    th.start()
    yield served, f"http://127.0.0.1:{srv.server_address[1]}"
    srv.shutdown()
    srv.server_close()


class _QuietHandler(http.server.SimpleHTTPRequestHandler):
    def log_message(self, *args):
        pass


def test_download_checksum_and_prepare(data_root, http_dir, tmp_path, run_cli):
    served, base = http_dir
    zpath = _make_zip(data_root / "esc50", served / "master.zip")
    digest = hashlib.sha256(zpath.read_bytes()).hexdigest()
    dest = tmp_path / "dl" / "ESC-50-master.zip"
    with pytest.raises(savn.DatasetError, match="SHA-256"):
        sounds.download_esc50(dest, url=f"{base}/master.zip", sha256="0" * 64, progress=False)
    assert not dest.exists() and not dest.with_name(dest.name + ".part").exists()
    got = sounds.download_esc50(dest, url=f"{base}/master.zip", sha256=digest, progress=False)
    assert got.read_bytes() == zpath.read_bytes()
    out = tmp_path / "bank"
    rc = run_cli(
        ["data", "esc50", "--download", "--url", f"{base}/master.zip", "--sha256", digest]
        + ["--archive", str(tmp_path / "dl2" / "a.zip"), "--out", str(out)]
    )
    assert rc == 0
    bank = sounds.load_bank(out)
    assert len(bank) == 10 and np.bincount(bank.class_ids).tolist() == [1] * 10
    with pytest.raises(savn.DatasetError, match="missing.zip: download failed"):
        sounds.download_esc50(tmp_path / "m.zip", url=f"{base}/missing.zip", progress=False)
    assert not (tmp_path / "m.zip").exists() and not (tmp_path / "b2").exists()


# ---------------------------------------------------------------------------------------------
# CLI
# ---------------------------------------------------------------------------------------------


@pytest.fixture
def run_cli(monkeypatch):
    """`savn.cli.main` with the command modules that exist on this branch (others merge later)."""
    mods = [m for m in cli.COMMAND_MODULES if importlib.util.find_spec(m) is not None]
    monkeypatch.setattr(cli, "COMMAND_MODULES", mods)
    return cli.main


def test_cli_registered():
    assert "savn.commands.data" in cli.COMMAND_MODULES


def test_cli_synth_show_viz(run_cli, tmp_path, capsys):
    out = tmp_path / "synth"
    assert run_cli(["data", "synth", "--out", str(out), "--per-class", "10"]) == 0
    bank = sounds.load_bank(out)
    assert len(bank) == 100
    np.testing.assert_array_equal(bank.clips, sounds.synth_bank(per_class=10).clips)
    assert "clock_alarm" in capsys.readouterr().out
    assert run_cli(["data", "show", str(out)]) == 0
    assert "100 clips" in capsys.readouterr().out
    png = tmp_path / "s.png"
    assert (
        run_cli(["viz", "sounds", "--bank", str(out), "--out", str(png), "--per-class", "2"]) == 0
    )
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 20000
    assert run_cli(["data", "show", str(tmp_path / "none")]) == 1
    assert "none" in capsys.readouterr().err


def test_cli_esc50(run_cli, tmp_path, capsys):
    src = _fake_esc50(tmp_path / "src", n_per_class=3, sr=16000, seconds=2.0)
    out = tmp_path / "bank"
    assert run_cli(["data", "esc50", "--source", str(src), "--out", str(out), "--seed", "2"]) == 0
    text = capsys.readouterr().out
    assert "no clips discarded" in text and "30 clips" in text
    assert len(sounds.load_bank(out)) == 30
    assert (out / "summary.csv").read_text().startswith("class_id,class,clips")
    assert run_cli(["data", "esc50", "--source", str(src), "--classes", "clock_tick,nope"]) == 1
    assert "nope" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        run_cli(["data", "esc50", "--help"])
    shutil.rmtree(out)
