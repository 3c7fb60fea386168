"""Sound banks: ESC-50 preparation, the embedded synthetic bank, heard/unheard splits.

A bank is a set of 1 s mono clips at 16 kHz (float32 [N, 16000]), each of one of the ten
indoor classes the report uses. Episodes draw one clip per source from a split of the bank:

- **heard**: every clip is in every split (train, val and test see the same sounds);
- **unheard**: per class the clips are divided 8:1:1 into train / val / test, no clip in two
  splits (seeded; see `unheard_splits`).

Two banks exist:

- `synth_bank()`: procedurally synthesised, embedded, deterministic in its seed, built in well
  under a second; the default (`sounds.bank: synth`), so savn runs with no download.
- `prepare_esc50()` / `savn data esc50`: the report's ESC-50 recipe (see its docstring), written
  to a folder that `load_bank()` reads back (`sounds.bank: esc50`, `sounds.path: DIR`).

Class ids follow the report's enumeration (section on the dataset: "1) vacuum cleaner, 2) door
wood knock, ..."), zero-based: `CLASSES[i]` is class id `i`.

Modules, one job each: `bank` (the Bank value, its folder format and summary), `resample`
(resampling and window selection), `esc50` (download and preparation), `synth` (the embedded
synthetic bank).
"""

from __future__ import annotations

import os
from pathlib import Path

from savn.sounds.bank import (
    BANK_JSON,
    BANK_NPZ,
    CLASSES,
    CLIP_SAMPLES,
    FORMAT_VERSION,
    SAMPLE_RATE,
    SPLIT_KINDS,
    SPLITS,
    SUMMARY_CSV,
    Bank,
    clean_stale,
    load_bank,
    summary_table,
    unheard_splits,
)
from savn.sounds.esc50 import (
    ESC50_SHA256,
    ESC50_URL,
    MAX_SOURCE_PEAK,
    default_esc50_bank_dir,
    download_esc50,
    prepare_esc50,
    read_discard_list,
    sha256_file,
)
from savn.sounds.resample import WINDOW_HOP_S, resample, select_window, window_energies
from savn.sounds.synth import SYNTH_GENERATORS, SYNTH_RMS, synth_bank, synth_clip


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


__all__ = [
    "BANK_JSON",
    "BANK_NPZ",
    "CLASSES",
    "CLIP_SAMPLES",
    "ESC50_SHA256",
    "ESC50_URL",
    "FORMAT_VERSION",
    "MAX_SOURCE_PEAK",
    "SAMPLE_RATE",
    "SPLITS",
    "SPLIT_KINDS",
    "SUMMARY_CSV",
    "SYNTH_GENERATORS",
    "SYNTH_RMS",
    "WINDOW_HOP_S",
    "Bank",
    "clean_stale",
    "default_esc50_bank_dir",
    "download_esc50",
    "get_bank",
    "load_bank",
    "prepare_esc50",
    "read_discard_list",
    "resample",
    "select_window",
    "sha256_file",
    "summary_table",
    "synth_bank",
    "synth_clip",
    "unheard_splits",
    "window_energies",
]
