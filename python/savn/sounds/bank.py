"""The sound bank: clips, classes, heard/unheard splits, the bank folder format (save, load)
and its summary table."""

from __future__ import annotations

import contextlib
import csv
import ctypes
import errno
import io
import json
import os
import shutil
import signal
import tempfile
import threading
import time
import zipfile
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from savn import DatasetError, SavnError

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

SPLITS = ("train", "val", "test")
SPLIT_KINDS = ("heard", "unheard")

BANK_JSON = "bank.json"
BANK_NPZ = "bank.npz"
SUMMARY_CSV = "summary.csv"
FORMAT_VERSION = 1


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
        finite = np.isfinite(clips).all(axis=1)
        if not finite.all():
            i = int(np.flatnonzero(~finite)[0])
            raise DatasetError(
                f"bank {name!r}: clip {i} has NaN or infinite samples ({int((~finite).sum())} "
                "clip(s) in all); expected finite audio"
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

    def save(self, out: str | os.PathLike, force: bool = False) -> Path:
        """Write the bank to folder `out` (bank.npz, bank.json, summary.csv) atomically: into a
        temporary sibling folder `.NAME.tmp-PID-*` first, then swapped with `out` in one
        `renameat2(RENAME_EXCHANGE)` where the OS has it, so `out` is never missing, not even
        for a process killed mid-swap (elsewhere: two renames with SIGINT/SIGTERM deferred, and
        a killed swap's `.NAME.old-PID` is put back by the next save).

        An existing `out` is replaced only if it is empty or a savn bank holding nothing but
        the bank's own files; anything else (a folder that is not a bank, or a bank with a
        user's extra files in it) raises `savn.SavnError` unless `force=True`. Temporary
        folders that killed runs (dead PIDs) left beside `out` are removed first."""
        out = Path(out)
        if out.parent.is_dir():
            clean_stale(out)
        _check_replaceable(out, force)
        out.parent.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.tmp-{os.getpid()}-", dir=out.parent))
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
        finally:
            # After an exchange `tmp` holds the old bank; after a failure, the partial new one.
            shutil.rmtree(tmp, ignore_errors=True)
        return out


def _json_default(o):
    if isinstance(o, np.generic):
        return o.item()
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


BANK_FILES = frozenset({BANK_JSON, BANK_NPZ, SUMMARY_CSV})
"""The files `Bank.save` writes; a bank folder holding anything else is not replaced silently."""


def _is_bank_json(path: Path) -> bool:
    try:
        doc = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError):
        return False
    return isinstance(doc, dict) and doc.get("format") == "savn-sound-bank"


def _check_replaceable(out: Path, force: bool = False) -> None:
    if not out.exists() and not out.is_symlink():
        return
    if not out.is_dir() or out.is_symlink():
        raise SavnError(
            f"{out}: exists and is not a folder; expected a bank folder to write (remove it "
            "or choose another --out)"
        )
    if force:
        return
    names = sorted(p.name for p in out.iterdir())
    if not names:
        return
    if BANK_JSON not in names or not _is_bank_json(out / BANK_JSON):
        raise SavnError(
            f"{out}: folder is not empty and is not a savn sound bank (no valid {BANK_JSON}); "
            "refusing to replace it (pass --force / force=True to replace it and everything "
            "in it)"
        )
    extra = [n for n in names if n not in BANK_FILES]
    if extra:
        shown = ", ".join(extra[:5]) + (f" and {len(extra) - 5} more" if len(extra) > 5 else "")
        raise SavnError(
            f"{out}: the bank folder also holds {shown}, which a new bank would delete; "
            "refusing to replace it (move them away, or pass --force / force=True)"
        )


def _pid_alive(pid: int) -> bool:
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except (PermissionError, OverflowError, ValueError):
        return True
    return True


_STALE_UNOWNED_S = 3600.0
"""Temporary folders without a PID in their name (savn before 0.1.x) count as stale after an
hour without changes."""


def clean_stale(out: str | os.PathLike) -> list[Path]:
    """Removes what killed saves of bank `out` left beside it: `.NAME.tmp-PID-*` folders of
    dead processes, and `.NAME.old-PID` (a bank moved aside mid-swap), which is renamed back
    to `out` when `out` is missing, else removed. Returns the paths removed or restored."""
    out = Path(out)
    done = []
    tmp_prefix, old_prefix = f".{out.name}.tmp-", f".{out.name}.old-"
    for p in sorted(out.parent.iterdir()):
        name = p.name
        if name.startswith(old_prefix):
            pid = name[len(old_prefix) :]
        elif name.startswith(tmp_prefix):
            pid = name[len(tmp_prefix) :].split("-", 1)[0]
        else:
            continue
        if pid.isdigit():
            if _pid_alive(int(pid)):
                continue
        else:
            try:
                if time.time() - p.stat().st_mtime < _STALE_UNOWNED_S:
                    continue
            except OSError:
                continue
        if name.startswith(old_prefix) and not out.exists() and (p / BANK_JSON).is_file():
            os.rename(p, out)
        else:
            shutil.rmtree(p, ignore_errors=True)
        done.append(p)
    return done


AT_FDCWD = -100
RENAME_EXCHANGE = 2


def _exchange(a: Path, b: Path) -> bool:
    """Atomically swaps two existing paths (Linux renameat2 RENAME_EXCHANGE). False where the
    OS or file system cannot (the caller falls back to two renames)."""
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        fn = libc.renameat2
    except (OSError, AttributeError):
        return False
    fn.argtypes = [ctypes.c_int, ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p, ctypes.c_uint]
    fn.restype = ctypes.c_int
    if fn(AT_FDCWD, os.fsencode(a), AT_FDCWD, os.fsencode(b), RENAME_EXCHANGE) == 0:
        return True
    err = ctypes.get_errno()
    if err in (errno.EINVAL, errno.ENOSYS, errno.ENOTSUP, errno.EPERM):
        return False
    raise OSError(err, os.strerror(err), str(b))


@contextlib.contextmanager
def _signals_deferred():
    """SIGINT and SIGTERM arriving inside the block are delivered when it ends (main thread
    only; elsewhere Python delivers signals to the main thread anyway)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    got: list[int] = []
    sigs = [signal.SIGINT, signal.SIGTERM]
    prev = {s: signal.signal(s, lambda n, _f: got.append(n)) for s in sigs}
    try:
        yield
    finally:
        for s, h in prev.items():
            signal.signal(s, h)
        for n in got:
            signal.raise_signal(n)


def _replace_dir(tmp: Path, out: Path) -> None:
    """Puts folder `tmp` at `out`. A missing `out` is a plain rename; an existing one is
    exchanged with `tmp` atomically (then `tmp` holds the old bank, for the caller to remove),
    or, where the OS cannot exchange, moved aside to `.NAME.old-PID` and `tmp` renamed in with
    signals deferred, `.old` put back on failure."""
    if not out.exists():
        os.rename(tmp, out)
        return
    if _exchange(tmp, out):
        return
    old = out.with_name(f".{out.name}.old-{os.getpid()}")
    shutil.rmtree(old, ignore_errors=True)
    with _signals_deferred():
        os.rename(out, old)
        try:
            os.rename(tmp, out)
        except BaseException:
            os.rename(old, out)
            raise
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
