"""Sound banks: ESC-50 preparation, the embedded synthetic bank, heard/unheard splits.

A bank is a set of 1 s mono clips at 16 kHz (float32 [N, 16000]), each of one of the ten
indoor classes the report uses. Episodes draw one clip per source from a split of the bank:

- **heard**: every clip is in every split (train, val and test see the same sounds);
- **unheard**: per class the clips are divided 8:1:1 into train / val / test, no clip in two
  splits (seeded; see `unheard_splits`).

Two banks exist:

- `synth_bank()`: procedurally synthesised, embedded, deterministic in its seed, built in well
  under a second; the default (`sounds: synth`), so savn runs with no download.
- `prepare_esc50()` / `savn data esc50`: the report's ESC-50 recipe (see its docstring), written
  to a folder that `load_bank()` reads back (`sounds: esc50`, `sounds_path: DIR`).

Class ids follow the report's enumeration (section on the dataset: "1) vacuum cleaner, 2) door
wood knock, ..."), zero-based: `CLASSES[i]` is class id `i`.
"""

from __future__ import annotations

import csv
import hashlib
import io
import json
import math
import os
import shutil
import tempfile
import urllib.error
import urllib.request
import warnings
import zipfile
from collections.abc import Iterable, Sequence
from pathlib import Path

import numpy as np

from savn import AudioError, DatasetError

SAMPLE_RATE = 16000
"""Sample rate of every bank clip (Hz)."""
CLIP_SAMPLES = 16000
"""Length of every bank clip: 1 s at `SAMPLE_RATE`."""

CLASSES: tuple[str, ...] = (
    "vacuum_cleaner",
    "door_wood_knock",
    "can_opening",
    "mouse_click",
    "clock_alarm",
    "keyboard_typing",
    "glass_breaking",
    "washing_machine",
    "clock_tick",
    "door_wood_creaks",
)
"""The ten classes in class-id order: the report's enumeration order, ESC-50 category names."""

WINDOW_HOP_S = 0.05
"""Hop of the sliding 1 s window in `select_window` (seconds; 800 samples at 16 kHz)."""

SPLITS = ("train", "val", "test")
SPLIT_KINDS = ("heard", "unheard")

ESC50_URL = "https://github.com/karoldvl/ESC-50/archive/master.zip"
"""The official ESC-50 archive (K. J. Piczak), about 646 MB."""
ESC50_SHA256 = "805afc618aff80eff0641d51311647871fead5807da68bb18e43a27db47a79ce"
"""SHA-256 recorded for `ESC50_URL` (645,695,005 bytes). GitHub builds the archive from the
repository's master branch; if the repository changes the digest changes, and `download_esc50`
says so and asks for `sha256=` explicitly."""

BANK_JSON = "bank.json"
BANK_NPZ = "bank.npz"
SUMMARY_CSV = "summary.csv"
FORMAT_VERSION = 1

_AUDIO_SUFFIXES = (".wav", ".flac", ".ogg")


# --------------------------------------------------------------------------------------------
# The bank
# --------------------------------------------------------------------------------------------


def unheard_splits(class_ids: np.ndarray, seed: int = 0) -> list[str]:
    """The unheard split of every clip: per class, its clips (in bank order) are shuffled with
    `numpy.random.default_rng([seed, class_id])` and the first round(0.8 n) go to train, the next
    round(0.1 n) (at least 1 when n >= 3) to val, the rest to test. 40 clips -> 32 / 4 / 4."""
    class_ids = np.asarray(class_ids, dtype=np.int64)
    out = [""] * len(class_ids)
    for cid in np.unique(class_ids):
        idx = np.flatnonzero(class_ids == cid)
        n = len(idx)
        perm = idx[np.random.default_rng([seed, int(cid)]).permutation(n)]
        n_val = max(1, round(0.1 * n)) if n >= 3 else 0
        n_test = max(1, round(0.1 * n)) if n >= 3 else 0
        n_train = n - n_val - n_test
        for k, i in enumerate(perm):
            out[i] = "train" if k < n_train else ("val" if k < n_train + n_val else "test")
    return out


class Bank:
    """A sound bank: 1 s mono clips at 16 kHz with a class per clip and a heard/unheard split.

    Attributes:
        clips: float32 [N, 16000], 16 kHz, 1 s each.
        classes: class names in class-id order (`CLASSES` for the standard banks).
        class_ids: int64 [N], index into `classes`.
        meta: one dict per clip: `class` (name), `id` (clip id, e.g. the ESC-50 file stem),
            `source_file`, `offset_s` (window start in the source clip, seconds), `split`
            (its unheard split: "train" | "val" | "test"), and what the bank's maker added
            (`energy_ratio`, `fold`, synthesis parameters, ...).
        sample_rate: 16000.
        name: "synth", "esc50", ... (written into episode datasets).
        info: free-form provenance (source, seed, preparation parameters).
    """

    def __init__(
        self,
        clips: np.ndarray,
        class_ids: np.ndarray,
        classes: Sequence[str] = CLASSES,
        meta: list[dict] | None = None,
        name: str = "bank",
        sample_rate: int = SAMPLE_RATE,
        split_seed: int = 0,
        info: dict | None = None,
    ):
        clips = np.asarray(clips)
        if clips.ndim != 2 or clips.shape[1] != CLIP_SAMPLES or clips.dtype != np.float32:
            raise DatasetError(
                f"bank {name!r}: clips must be float32 [N, {CLIP_SAMPLES}], "
                f"got {clips.dtype} {list(clips.shape)}"
            )
        class_ids = np.asarray(class_ids, dtype=np.int64)
        if class_ids.shape != (len(clips),):
            raise DatasetError(f"bank {name!r}: {len(clips)} clips but {len(class_ids)} class ids")
        classes = list(classes)
        if len(class_ids) and (class_ids.min() < 0 or class_ids.max() >= len(classes)):
            raise DatasetError(f"bank {name!r}: class ids outside 0..{len(classes) - 1}")
        if sample_rate != SAMPLE_RATE:
            raise DatasetError(f"bank {name!r}: sample rate {sample_rate}, expected {SAMPLE_RATE}")
        if meta is None:
            meta = [
                {"id": f"{name}-{i}", "source_file": None, "offset_s": 0.0}
                for i in range(len(clips))
            ]
        if len(meta) != len(clips):
            raise DatasetError(f"bank {name!r}: {len(clips)} clips but {len(meta)} meta rows")
        meta = [dict(m) for m in meta]
        if any(m.get("split") not in SPLITS for m in meta):
            for m, s in zip(meta, unheard_splits(class_ids, split_seed), strict=True):
                m["split"] = s
        for m, cid in zip(meta, class_ids, strict=True):
            if m.setdefault("class", classes[cid]) != classes[cid]:
                raise DatasetError(
                    f"bank {name!r}: clip {m.get('id')} has class {m['class']!r} in its meta "
                    f"but class id {cid} ({classes[cid]!r})"
                )
        self.clips = clips
        self.class_ids = class_ids
        self.classes = classes
        self.meta = meta
        self.name = name
        self.sample_rate = sample_rate
        self.info = dict(info or {})

    def __len__(self) -> int:
        return len(self.clips)

    def __repr__(self) -> str:
        return f"Bank(name={self.name!r}, clips={len(self)}, classes={len(self.classes)})"

    def split_indices(self, split_kind: str, split: str) -> np.ndarray:
        """Indices (int64, ascending) of the clips an episode of `split` may draw.

        `split_kind` "heard": all clips, whatever the split; "unheard": the clips whose
        `meta["split"] == split` (disjoint across train / val / test, 8:1:1 per class)."""
        if split_kind not in SPLIT_KINDS:
            raise ValueError(f"split kind {split_kind!r}: expected one of {SPLIT_KINDS}")
        if split not in SPLITS:
            raise ValueError(f"split {split!r}: expected one of {SPLITS}")
        if split_kind == "heard":
            return np.arange(len(self), dtype=np.int64)
        return np.array([i for i, m in enumerate(self.meta) if m["split"] == split], dtype=np.int64)

    def class_indices(self, class_name: str) -> np.ndarray:
        """Indices of the clips of one class."""
        if class_name not in self.classes:
            raise ValueError(f"unknown class {class_name!r}; the bank has {self.classes}")
        return np.flatnonzero(self.class_ids == self.classes.index(class_name)).astype(np.int64)

    def save(self, out: str | os.PathLike) -> Path:
        """Write the bank to folder `out` (bank.npz, bank.json, summary.csv) atomically: into a
        temporary sibling folder first, renamed over `out` at the end. An existing `out` is
        replaced only if it is a bank (has bank.json) or empty."""
        out = Path(out)
        _check_replaceable(out)
        out.parent.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.tmp-", dir=out.parent))
        try:
            np.savez(tmp / BANK_NPZ, clips=self.clips, class_ids=self.class_ids)
            doc = {
                "format": "savn-sound-bank",
                "version": FORMAT_VERSION,
                "name": self.name,
                "sample_rate": self.sample_rate,
                "clip_samples": CLIP_SAMPLES,
                "classes": self.classes,
                "info": self.info,
                "clips": self.meta,
            }
            (tmp / BANK_JSON).write_text(json.dumps(doc, indent=1, default=_json_default))
            (tmp / SUMMARY_CSV).write_text(summary_table(self, fmt="csv"))
            _replace_dir(tmp, out)
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            raise
        return out


def _json_default(o):
    if isinstance(o, np.generic):
        return o.item()
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


def _check_replaceable(out: Path) -> None:
    if out.exists():
        if not out.is_dir():
            raise ValueError(f"{out}: exists and is not a folder; expected a bank folder to write")
        if any(out.iterdir()) and not (out / BANK_JSON).exists():
            raise ValueError(
                f"{out}: folder is not empty and holds no {BANK_JSON}; refusing to replace it"
            )


def _replace_dir(tmp: Path, out: Path) -> None:
    """Rename `tmp` to `out`; an existing `out` is moved aside first and removed after."""
    old = None
    if out.exists():
        old = out.with_name(f".{out.name}.old-{os.getpid()}")
        shutil.rmtree(old, ignore_errors=True)
        out.rename(old)
    try:
        tmp.rename(out)
    except BaseException:
        if old is not None:
            old.rename(out)
        raise
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)


def summary_table(bank: Bank, fmt: str = "text") -> str:
    """Per class: clips, unheard train / val / test counts, mean RMS and peak.

    `fmt` "text" (aligned columns, for the terminal) or "csv"."""
    header = ["class_id", "class", "clips", "train", "val", "test", "rms", "peak"]
    rows = []
    for cid, cname in enumerate(bank.classes):
        idx = np.flatnonzero(bank.class_ids == cid)
        splits = [bank.meta[i]["split"] for i in idx]
        x = bank.clips[idx].astype(np.float64)
        rms = float(np.sqrt(np.mean(x**2))) if len(idx) else 0.0
        peak = float(np.abs(x).max()) if len(idx) else 0.0
        rows.append(
            [cid, cname, len(idx)]
            + [splits.count(s) for s in SPLITS]
            + [f"{rms:.4f}", f"{peak:.4f}"]
        )
    if fmt == "csv":
        buf = io.StringIO()
        w = csv.writer(buf, lineterminator="\n")
        w.writerow(header)
        w.writerows(rows)
        return buf.getvalue()
    cells = [header] + [[str(c) for c in r] for r in rows]
    widths = [max(len(r[k]) for r in cells) for k in range(len(header))]
    lines = [
        "  ".join(
            c.rjust(wd) if k != 1 else c.ljust(wd)
            for k, (c, wd) in enumerate(zip(r, widths, strict=True))
        )
        for r in cells
    ]
    lines.append(f"{len(bank)} clips, bank {bank.name!r}, {bank.sample_rate} Hz, 1 s each")
    return "\n".join(lines) + "\n"


def load_bank(path: str | os.PathLike) -> Bank:
    """Read a bank written by `Bank.save` / `prepare_esc50` / `savn data ...`.

    `path` is the bank folder or its bank.json or bank.npz. Raises `FileNotFoundError` if it
    is missing and `savn.DatasetError` (naming the file) if it is malformed."""
    path = Path(path)
    folder = path.parent if path.name in (BANK_JSON, BANK_NPZ) else path
    jpath, npath = folder / BANK_JSON, folder / BANK_NPZ
    for p in (jpath, npath):
        if not p.exists():
            raise FileNotFoundError(
                f"{p}: no such file; expected a sound bank folder with {BANK_JSON} and "
                f"{BANK_NPZ} (make one with `savn data esc50` or `savn data synth`)"
            )
    try:
        doc = json.loads(jpath.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise DatasetError(f"{jpath}: not valid JSON ({e})") from e
    if not isinstance(doc, dict) or doc.get("format") != "savn-sound-bank":
        raise DatasetError(f"{jpath}: not a savn sound bank (expected format 'savn-sound-bank')")
    if doc.get("version") != FORMAT_VERSION:
        raise DatasetError(f"{jpath}: bank version {doc.get('version')}, expected {FORMAT_VERSION}")
    for key in ("name", "classes", "clips", "sample_rate"):
        if key not in doc:
            raise DatasetError(f"{jpath}: missing field {key!r}")
    try:
        with np.load(npath, allow_pickle=False) as z:
            clips, class_ids = z["clips"], z["class_ids"]
    except (OSError, ValueError, KeyError, zipfile.BadZipFile) as e:
        raise DatasetError(
            f"{npath}: cannot read clips ({e}); expected arrays 'clips', 'class_ids'"
        ) from e
    try:
        return Bank(
            clips,
            class_ids,
            doc["classes"],
            doc["clips"],
            name=doc["name"],
            sample_rate=doc["sample_rate"],
            info=doc.get("info"),
        )
    except DatasetError as e:
        raise DatasetError(f"{folder}: {e}") from e


def default_esc50_bank_dir() -> Path:
    """Where `savn data esc50` writes and `get_bank("esc50")` reads by default:
    `$SAVN_DATA/sounds/esc50`, `$SAVN_DATA` defaulting to `./data`."""
    return Path(os.environ.get("SAVN_DATA", "data")) / "sounds" / "esc50"


def get_bank(spec: str = "synth", path: str | os.PathLike | None = None, seed: int = 0) -> Bank:
    """The bank a config names (`sounds: synth | esc50`, `sounds_path: ...`).

    - "synth": `synth_bank(seed)` (or the saved bank at `path` when given);
    - "esc50": the prepared bank at `path`, default `default_esc50_bank_dir()`;
    - anything else is taken as the path of a prepared bank."""
    if spec == "synth":
        return load_bank(path) if path else synth_bank(seed=seed)
    if spec == "esc50":
        p = Path(path) if path else default_esc50_bank_dir()
        if not p.exists():
            raise FileNotFoundError(
                f"{p}: no prepared ESC-50 bank; run `savn data esc50 --source DIR --out {p}` "
                "(or --download), or set sounds: synth"
            )
        return load_bank(p)
    return load_bank(spec)


# --------------------------------------------------------------------------------------------
# Resampling and window selection
# --------------------------------------------------------------------------------------------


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


# --------------------------------------------------------------------------------------------
# ESC-50 preparation
# --------------------------------------------------------------------------------------------


class _Source:
    """An ESC-50 layout in a folder or a zip: a metadata csv (meta/esc50.csv or meta.csv, at
    the top or one folder down, as in the official ESC-50-master.zip) and audio/ beside it."""

    def __init__(self, source: str | os.PathLike):
        self.path = Path(source)
        if not self.path.exists():
            raise FileNotFoundError(
                f"{self.path}: no such file or folder; expected an ESC-50 folder (meta.csv or "
                "meta/esc50.csv, and audio/) or the ESC-50 zip"
            )
        self.zip = None
        if self.path.is_file():
            if not zipfile.is_zipfile(self.path):
                raise DatasetError(f"{self.path}: not a folder or a zip archive; expected ESC-50")
            self.zip = zipfile.ZipFile(self.path)
            names = set(self.zip.namelist())
            cands = [n for n in names if n.endswith(("meta/esc50.csv", "meta.csv"))]
            cands = [n for n in cands if n.count("/") <= 2]
            if not cands:
                raise DatasetError(f"{self.path}: no meta/esc50.csv or meta.csv in the archive")
            meta = min(cands, key=lambda n: (n.count("/"), n))
            root = (
                meta[: -len("meta/esc50.csv")]
                if meta.endswith("meta/esc50.csv")
                else meta[: -len("meta.csv")]
            )
            self.meta_name = meta
            self.audio_prefix = root + "audio/"
            self._members = names
        else:
            found = None
            for root in [self.path] + sorted(p for p in self.path.iterdir() if p.is_dir()):
                for rel in ("meta/esc50.csv", "meta.csv"):
                    if (root / rel).is_file():
                        found = (root, root / rel)
                        break
                if found:
                    break
            if not found:
                raise DatasetError(
                    f"{self.path}: no meta/esc50.csv or meta.csv here or one folder down; "
                    "expected the ESC-50 layout"
                )
            self.root, self.meta_path = found
            self.meta_name = str(self.meta_path)

    def rows(self) -> list[dict]:
        text = (
            self.zip.read(self.meta_name).decode("utf-8")
            if self.zip
            else self.meta_path.read_text(encoding="utf-8")
        )
        reader = csv.DictReader(io.StringIO(text))
        missing = {"filename", "category"} - set(reader.fieldnames or [])
        if missing:
            raise DatasetError(f"{self.meta_name}: missing column(s) {sorted(missing)}")
        return list(reader)

    def resolve(self, filename: str) -> str:
        """The audio member/file for a meta filename: as written, else the same stem with
        another audio suffix (the 16 kHz copy lists .wav but holds .flac)."""
        stem = Path(filename).stem
        cands = [filename] + [stem + s for s in _AUDIO_SUFFIXES]
        for c in cands:
            if self.zip is not None:
                if self.audio_prefix + c in self._members:
                    return self.audio_prefix + c
            elif (self.root / "audio" / c).is_file():
                return str(self.root / "audio" / c)
        where = f"{self.path}:{self.audio_prefix}" if self.zip else str(self.root / "audio")
        raise FileNotFoundError(
            f"{where}/{filename}: audio file listed in {self.meta_name} is missing "
            f"(looked for {', '.join(cands)})"
        )

    def display(self, name: str) -> str:
        return f"{self.path}:{name}" if self.zip else name

    def read(self, name: str) -> tuple[np.ndarray, int]:
        import soundfile as sf

        shown = self.display(name)
        try:
            f = io.BytesIO(self.zip.read(name)) if self.zip else name
            data, sr = sf.read(f, dtype="float64", always_2d=True)
        except Exception as e:  # soundfile raises LibsndfileError/RuntimeError/TypeError
            raise AudioError(
                f"{shown}: cannot decode audio ({e}); expected WAV, FLAC or OGG"
            ) from e
        return data.mean(axis=1), int(sr)


def read_discard_list(path: str | os.PathLike) -> set[str]:
    """Clip ids (file stems such as `1-100210-A-36`, or file names) from a text file, one per
    line; blank lines and `#` comments ignored."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(
            f"{path}: discard list not found (expected a text file of clip ids)"
        )
    ids = set()
    for line in path.read_text().splitlines():
        line = line.split("#", 1)[0].strip()
        if line:
            ids.add(Path(line).stem)
    return ids


def prepare_esc50(
    source: str | os.PathLike,
    out: str | os.PathLike | None,
    classes: Sequence[str] = CLASSES,
    discard: str | os.PathLike | Iterable[str] | None = None,
    seed: int = 0,
    progress: bool = True,
) -> Bank:
    """Prepare the report's ESC-50 bank from `source` (folder or zip, see `_Source`).

    For every clip of the selected `classes` (meta `category`) not in `discard`:
    1. read it (soundfile; any rate >= 16 kHz, channels averaged to mono);
    2. resample to 16 kHz (`resample`: polyphase anti-aliased FIR), the whole clip, so the
       window has no filter edge effects;
    3. choose the 1 s window by `select_window` (50 ms hop, the highest-energy window, which is
       never below the clip's average energy for 5 s clips; `energy_ratio` in the meta records
       window / clip average energy);
    4. normalise every chunk to the same energy (sum of squares), the mean energy of the
       resampled chunks before normalisation (the report's rule).

    `discard`: a file of clip ids (or an iterable of ids) to leave out, for chunks a person
    judged uninformative by listening (the report dropped 13 of 400; savn cannot listen, so the
    default discards none). Ids absent from the source are listed in `info["discard_missing"]`.

    The bank is written to `out` (if not None) atomically by `Bank.save`: any bad input raises
    before anything is written, and an existing bank at `out` is left as it was.
    Errors name the file: `FileNotFoundError` (missing folder or clip), `savn.AudioError`
    (corrupt file, shorter than 1 s, sample rate below 16 kHz, silent), `savn.DatasetError`
    (no metadata, unknown class)."""
    from tqdm import tqdm

    src = _Source(source)
    rows = src.rows()
    classes = list(classes)
    present = sorted({r["category"] for r in rows})
    unknown = [c for c in classes if c not in present]
    if unknown:
        raise DatasetError(
            f"{src.meta_name}: unknown class(es) {unknown}; the metadata has {present}"
        )
    if len(set(classes)) != len(classes):
        raise DatasetError(f"class list has duplicates: {classes}")
    if discard is None:
        drop: set[str] = set()
    elif isinstance(discard, (str, os.PathLike)):
        drop = read_discard_list(discard)
    else:
        drop = {Path(d).stem for d in discard}
    sel = [r for r in rows if r["category"] in classes]
    stems = {Path(r["filename"]).stem for r in sel}
    missing_discards = sorted(drop - stems)
    sel = [r for r in sel if Path(r["filename"]).stem not in drop]
    sel.sort(key=lambda r: (classes.index(r["category"]), r["filename"]))
    if not sel:
        raise DatasetError(f"{src.meta_name}: no clips left for classes {classes}")

    chunks, meta = [], []
    for r in tqdm(sel, desc="ESC-50 clips", unit="clip", disable=not progress):
        name = src.resolve(r["filename"])
        shown = src.display(name)
        x, sr = src.read(name)
        if sr < SAMPLE_RATE:
            raise AudioError(
                f"{shown}: sample rate {sr} Hz; expected at least {SAMPLE_RATE} Hz (bank rate)"
            )
        if len(x) < sr:
            raise AudioError(
                f"{shown}: {len(x)} samples at {sr} Hz = {len(x) / sr:.3f} s; expected at least 1 s"
            )
        y = resample(x, sr, SAMPLE_RATE)
        start, ratio = select_window(y, SAMPLE_RATE)
        chunk = y[start : start + CLIP_SAMPLES]
        energy = float(np.sum(chunk * chunk))
        if energy <= 0.0:
            raise AudioError(f"{shown}: silent (zero energy); expected a sound")
        if ratio < 1.0:
            warnings.warn(
                f"{shown}: no 1 s window reaches the clip's average energy "
                f"(best {ratio:.3f} of it; clip length {len(x) / sr:.3f} s)",
                stacklevel=2,
            )
        chunks.append(chunk)
        m = {
            "id": Path(r["filename"]).stem,
            "class": r["category"],
            "source_file": Path(name).name,
            "source_sample_rate": sr,
            "source_seconds": len(x) / sr,
            "offset_s": start / SAMPLE_RATE,
            "energy_ratio": ratio,
            "energy_before": energy,
        }
        for key in ("fold", "src_file", "take", "target", "esc10"):
            if key in r:
                m[key] = r[key]
        meta.append(m)

    energies = np.array([m["energy_before"] for m in meta])
    target = float(energies.mean())
    clips = np.stack([c * math.sqrt(target / e) for c, e in zip(chunks, energies, strict=True)])
    class_ids = np.array([classes.index(m["class"]) for m in meta], dtype=np.int64)
    info = {
        "source": str(src.path),
        "meta": str(src.meta_name),
        "classes": classes,
        "discarded": sorted(drop & stems),
        "discard_missing": missing_discards,
        "split_seed": seed,
        "window_hop_s": WINDOW_HOP_S,
        "window_rule": "highest-energy 1 s window, ties to earliest",
        "target_energy": target,
        "resampler": "polyphase Kaiser(5) FIR, resample_poly design",
    }
    bank = Bank(
        clips.astype(np.float32), class_ids, classes, meta, name="esc50", split_seed=seed, info=info
    )
    if out is not None:
        bank.save(out)
    return bank


def download_esc50(
    dest: str | os.PathLike,
    url: str = ESC50_URL,
    sha256: str | None = ESC50_SHA256,
    progress: bool = True,
    timeout: float = 60.0,
) -> Path:
    """Download the ESC-50 archive to file `dest` (kept if already there with the right digest).

    The archive streams to `dest`.part with a tqdm bar, its SHA-256 is checked against `sha256`
    (None: not checked, the digest is printed in the error-free case by the CLI), and only then
    renamed to `dest`. A mismatch raises `savn.DatasetError` naming the url and both digests and
    removes the partial file."""
    from tqdm import tqdm

    dest = Path(dest)
    if dest.is_file() and sha256 is not None and _sha256(dest) == sha256.lower():
        return dest
    dest.parent.mkdir(parents=True, exist_ok=True)
    part = dest.with_name(dest.name + ".part")
    h = hashlib.sha256()
    try:
        with urllib.request.urlopen(url, timeout=timeout) as resp, open(part, "wb") as f:
            total = int(resp.headers.get("Content-Length") or 0) or None
            with tqdm(
                total=total,
                unit="B",
                unit_scale=True,
                desc=f"download {dest.name}",
                disable=not progress,
            ) as bar:
                while True:
                    buf = resp.read(1 << 20)
                    if not buf:
                        break
                    f.write(buf)
                    h.update(buf)
                    bar.update(len(buf))
        digest = h.hexdigest()
        if sha256 is not None and digest != sha256.lower():
            raise DatasetError(
                f"{url}: SHA-256 {digest}, expected {sha256.lower()}; the download is corrupt or "
                "the archive changed upstream (pass the new digest explicitly if you trust it)"
            )
    except urllib.error.URLError as e:
        part.unlink(missing_ok=True)
        raise DatasetError(f"{url}: download failed ({e}); expected the ESC-50 zip") from e
    except BaseException:
        part.unlink(missing_ok=True)
        raise
    part.rename(dest)
    return dest


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for buf in iter(lambda: f.read(1 << 20), b""):
            h.update(buf)
    return h.hexdigest()


# --------------------------------------------------------------------------------------------
# The embedded synthetic bank
# --------------------------------------------------------------------------------------------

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
