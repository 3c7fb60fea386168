"""`savn data esc50 | synth | show` (sound banks) and `savn viz sounds` (spectrogram grid)."""

from __future__ import annotations

import argparse
from pathlib import Path

from savn.commands import positive_int

FORCE_HELP = (
    "replace --out even if it is not a savn bank or holds other files (they are deleted); "
    "without it such a folder is left untouched and the command fails"
)


def register(groups) -> None:
    data = groups["data"]

    p = data.add_parser(
        "esc50",
        help="prepare the ESC-50 bank (report's recipe: 1 s windows, 16 kHz, equal energy)",
        description=(
            "Prepare the report's ESC-50 sound bank: for every clip of the selected classes, "
            "resample to 16 kHz (polyphase anti-aliased), take the highest-energy 1 s window "
            "(50 ms hop; never below the clip's average energy), and normalise all chunks to "
            "their mean energy. Writes bank.npz, bank.json and summary.csv to --out, atomically."
        ),
    )
    p.add_argument(
        "--source",
        help="ESC-50 folder (meta.csv or meta/esc50.csv, audio/) or the ESC-50 zip",
    )
    p.add_argument(
        "--out",
        default=None,
        help="bank folder to write (default: $SAVN_DATA/sounds/esc50; $SAVN_DATA: ./data)",
    )
    p.add_argument(
        "--download",
        action="store_true",
        help="download the official ESC-50 archive first (about 646 MB) and prepare from it",
    )
    p.add_argument("--url", default=None, help="archive URL for --download (default: official)")
    p.add_argument(
        "--sha256",
        default=None,
        help="expected SHA-256 of the archive ('none' to skip the check; default: the pinned one)",
    )
    p.add_argument(
        "--archive",
        default=None,
        help="where --download keeps the zip (default: beside --out, ESC-50-master.zip)",
    )
    p.add_argument(
        "--classes",
        default=None,
        help="comma-separated ESC-50 categories (default: the report's ten, in class-id order)",
    )
    p.add_argument(
        "--discard",
        default=None,
        help="text file of clip ids to leave out (default: none; the report dropped 13 by ear)",
    )
    p.add_argument("--seed", type=int, default=0, help="seed of the unheard 8:1:1 splits")
    p.add_argument("--force", action="store_true", help=FORCE_HELP)
    p.set_defaults(func=cmd_esc50)

    p = data.add_parser(
        "synth",
        help="write the embedded synthetic bank (10 classes, procedurally generated)",
        description=(
            "Write the synthetic sound bank (the default bank, needing no download) to a "
            "folder in the same format as the ESC-50 bank."
        ),
    )
    p.add_argument("--out", required=True, help="bank folder to write")
    p.add_argument("--seed", type=int, default=0, help="synthesis and split seed")
    p.add_argument(
        "--per-class", type=positive_int, default=40, help="clips per class (default 40)"
    )
    p.add_argument("--force", action="store_true", help=FORCE_HELP)
    p.set_defaults(func=cmd_synth)

    p = data.add_parser(
        "show",
        help="print a bank's summary table",
        description="Print the per-class summary of a bank: 'synth', 'esc50' or a bank folder.",
    )
    p.add_argument("bank", nargs="?", default="synth", help="synth | esc50 | PATH")
    p.set_defaults(func=cmd_show)

    p = groups["viz"].add_parser(
        "sounds",
        help="spectrogram grid of a sound bank, one row per class (PNG)",
        description="Draw log-magnitude spectrograms of a few clips of every class into a PNG.",
    )
    p.add_argument("--bank", default="synth", help="synth | esc50 | PATH (default synth)")
    p.add_argument("--out", default="sounds.png", help="PNG to write (default sounds.png)")
    p.add_argument(
        "--per-class", type=positive_int, default=4, help="clips shown per class (default 4)"
    )
    p.add_argument("--seed", type=int, default=0, help="which clips to show (seeded choice)")
    p.set_defaults(func=cmd_viz_sounds)


def cmd_esc50(args: argparse.Namespace) -> int:
    from savn import sounds

    out = Path(args.out) if args.out else sounds.default_esc50_bank_dir()
    source = args.source
    if args.download:
        sha = sounds.ESC50_SHA256 if args.sha256 is None else args.sha256
        sha = None if sha.lower() == "none" else sha
        archive = Path(args.archive) if args.archive else out.parent / "ESC-50-master.zip"
        source = sounds.download_esc50(archive, url=args.url or sounds.ESC50_URL, sha256=sha)
        print(f"archive {source} (sha256 {sounds.sha256_file(Path(source))})")
    if source is None:
        raise ValueError("savn data esc50: give --source DIR_OR_ZIP or --download")
    classes = [c.strip() for c in args.classes.split(",")] if args.classes else sounds.CLASSES
    bank = sounds.prepare_esc50(
        source, out, classes=classes, discard=args.discard, seed=args.seed, force=args.force
    )
    print(sounds.summary_table(bank), end="")
    if not args.discard:
        print("no clips discarded (the report dropped 13 of 400 by listening; see --discard)")
    print(f"wrote {out}")
    return 0


def cmd_synth(args: argparse.Namespace) -> int:
    from savn import sounds

    bank = sounds.synth_bank(seed=args.seed, per_class=args.per_class)
    bank.save(args.out, force=args.force)
    print(sounds.summary_table(bank), end="")
    print(f"wrote {args.out}")
    return 0


def cmd_show(args: argparse.Namespace) -> int:
    from savn import sounds

    print(sounds.summary_table(sounds.get_bank(args.bank)), end="")
    return 0


def cmd_viz_sounds(args: argparse.Namespace) -> int:
    from savn import sounds
    from savn.viz.sounds import plot_sounds

    out = plot_sounds(sounds.get_bank(args.bank), args.out, args.per_class, args.seed)
    print(f"wrote {out}")
    return 0
