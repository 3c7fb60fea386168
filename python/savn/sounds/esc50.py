"""ESC-50: the download (pinned digest) and the report's preparation recipe."""

from __future__ import annotations

import csv
import hashlib
import io
import math
import os
import urllib.error
import urllib.request
import warnings
import zipfile
from collections.abc import Iterable, Sequence
from pathlib import Path

import numpy as np

from savn import AudioError, DatasetError
from savn.sounds.bank import (
    CLASSES,
    CLIP_SAMPLES,
    SAMPLE_RATE,
    Bank,
    _check_replaceable,
    clean_stale,
)
from savn.sounds.resample import WINDOW_HOP_S, resample, select_window

ESC50_URL = "https://github.com/karoldvl/ESC-50/archive/master.zip"
"""The official ESC-50 archive (K. J. Piczak), about 646 MB."""
ESC50_SHA256 = "805afc618aff80eff0641d51311647871fead5807da68bb18e43a27db47a79ce"
"""SHA-256 recorded for `ESC50_URL` (645,695,005 bytes). GitHub builds the archive from the
repository's master branch; if the repository changes the digest changes, and `download_esc50`
says so and asks for `sha256=` explicitly."""

_AUDIO_SUFFIXES = (".wav", ".flac", ".ogg")


def default_esc50_bank_dir() -> Path:
    """Where `savn data esc50` writes and `get_bank("esc50")` reads by default:
    `$SAVN_DATA/sounds/esc50`, `$SAVN_DATA` defaulting to `./data`."""
    return Path(os.environ.get("SAVN_DATA", "data")) / "sounds" / "esc50"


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
        rows = list(reader)
        seen: dict[str, int] = {}
        for k, r in enumerate(rows):
            # Row k is line k + 2 of the file (line 1 is the header).
            stem = Path(r.get("filename") or "").stem
            if not stem:
                raise DatasetError(f"{self.meta_name}: row {k + 2}: empty `filename`")
            if stem in seen:
                raise DatasetError(
                    f"{self.meta_name}: row {k + 2} lists clip {stem!r} ({r['filename']}) "
                    f"again (first on row {seen[stem]}); each clip must appear once, or it "
                    "could land in two unheard splits"
                )
            seen[stem] = k + 2
        return rows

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
    force: bool = False,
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
    before anything is written, and an existing bank at `out` is left as it was. An `out`
    that is not a savn bank, or holds files besides the bank's, is refused before any work
    unless `force` (see `Bank.save`).
    Errors name the file: `FileNotFoundError` (missing folder or clip), `savn.AudioError`
    (corrupt file, shorter than 1 s, sample rate below 16 kHz, silent, a sample that is NaN or
    infinite or beyond +-`MAX_SOURCE_PEAK`), `savn.DatasetError` (no metadata, unknown class,
    a clip listed twice in the metadata, naming both rows)."""
    from tqdm import tqdm

    if out is not None:
        out = Path(out)
        if out.parent.is_dir():
            clean_stale(out)
        _check_replaceable(out, force)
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
        _check_samples(x, shown)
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
        bank.save(out, force=force)
    return bank


MAX_SOURCE_PEAK = 100.0
"""Largest |sample| accepted in a source file (decoded to float; PCM files lie in [-1, 1]).
Float files may exceed full scale a little; 40 dB over it is a corrupt or wrongly scaled file,
whose energy would dominate the bank's normalisation."""


def _check_samples(x: np.ndarray, shown: str) -> None:
    """Raises AudioError naming the file if a sample is NaN, infinite or beyond
    +-MAX_SOURCE_PEAK (one bad file would otherwise corrupt every clip of the bank through the
    common energy normalisation)."""
    bad = np.flatnonzero(~np.isfinite(x))
    if len(bad):
        i = int(bad[0])
        raise AudioError(
            f"{shown}: sample {i} ({i / max(len(x), 1):.0%} into the file) is {x[i]}, and "
            f"{len(bad)} sample(s) in all are not finite; expected finite audio"
        )
    if len(x):
        i = int(np.argmax(np.abs(x)))
        if abs(x[i]) > MAX_SOURCE_PEAK:
            raise AudioError(
                f"{shown}: sample {i} has amplitude {x[i]:.3g}; expected |x| <= "
                f"{MAX_SOURCE_PEAK:g} (full scale is 1): a corrupt or wrongly scaled file"
            )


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
    if dest.is_file() and sha256 is not None and sha256_file(dest) == sha256.lower():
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


def sha256_file(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for buf in iter(lambda: f.read(1 << 20), b""):
            h.update(buf)
    return h.hexdigest()
