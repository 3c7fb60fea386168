"""Copies the small outputs of finished runs into the repository's results/ folder, so a later
session (or a fresh machine) builds on them without the run directories: the resolved config,
metrics.jsonl, eval.jsonl and the evaluation summaries and per-episode JSONL under eval/.
Never checkpoints, TensorBoard events, episode sets or audio.

    python scripts/export_run.py results/30-learning-cheaply runs/abl-base runs/abl-warm48k
    python scripts/export_run.py results/30-learning-cheaply --summary runs/rps/x.json

A run directory must hold config.yaml and metrics.jsonl; a file over 4 MB is refused (results/
is for small outputs); an existing destination is replaced only with --force."""

from __future__ import annotations

import argparse
import shutil
import sys
from pathlib import Path

FILES = ("config.yaml", "metrics.jsonl", "eval.jsonl")
MAX_BYTES = 4 * 1024 * 1024


def small(p: Path) -> Path:
    if p.stat().st_size > MAX_BYTES:
        raise SystemExit(f"export_run: {p}: {p.stat().st_size} bytes, over the 4 MB limit")
    return p


def export_run(run: Path, dest: Path, force: bool) -> list[Path]:
    for f in ("config.yaml", "metrics.jsonl"):
        if not (run / f).is_file():
            raise SystemExit(f"export_run: run directory {run}: no {f}")
    out = dest / run.name
    if out.exists() and not force:
        raise SystemExit(f"export_run: {out} exists (pass --force to replace it)")
    picked = [small(run / f) for f in FILES if (run / f).is_file()]
    picked += [small(p) for p in sorted((run / "eval").glob("*.json*")) if p.is_file()]
    tmp = out.with_name(f".{out.name}.tmp")
    shutil.rmtree(tmp, ignore_errors=True)
    for p in picked:
        rel = p.relative_to(run)
        (tmp / rel).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(p, tmp / rel)
    shutil.rmtree(out, ignore_errors=True)
    tmp.rename(out)
    return [out / p.relative_to(run) for p in picked]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("dest", help="results folder, e.g. results/30-learning-cheaply")
    ap.add_argument("runs", nargs="*", help="run directories")
    ap.add_argument("--summary", nargs="*", default=[], help="baseline summary JSON files")
    ap.add_argument("--force", action="store_true", help="replace existing exports")
    a = ap.parse_args(argv)
    dest = Path(a.dest)
    dest.mkdir(parents=True, exist_ok=True)
    for r in a.runs:
        for p in export_run(Path(r), dest, a.force):
            print(p)
    for s in a.summary:
        s = small(Path(s))
        (dest / "baselines").mkdir(exist_ok=True)
        for p in (s, s.with_suffix(".jsonl")):
            if p.is_file():
                shutil.copy2(small(p), dest / "baselines" / p.name)
                print(dest / "baselines" / p.name)
    return 0


if __name__ == "__main__":
    sys.exit(main())
