"""Checkpoint files: written atomically (temp file in the same folder, fsync, rename) with a
SHA-256 of the payload, so a crash never leaves a half-written checkpoint under the final name
and a corrupt or truncated file is recognised and named."""

from __future__ import annotations

import hashlib
import io
import os
from pathlib import Path

import torch

from savn import SavnError

MAGIC = b"SAVNCKPT1\n"


class CheckpointError(SavnError):
    """A checkpoint file is missing its header, truncated or corrupt."""


def save_atomic(path, obj) -> None:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    buf = io.BytesIO()
    torch.save(obj, buf)
    data = buf.getvalue()
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    try:
        with open(tmp, "wb") as f:
            f.write(MAGIC)
            f.write(hashlib.sha256(data).digest())
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
        dfd = os.open(path.parent, os.O_RDONLY)
        try:
            os.fsync(dfd)
        finally:
            os.close(dfd)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def load_checkpoint(path, map_location="cpu") -> dict:
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"checkpoint {path}: not found")
    raw = path.read_bytes()
    head = len(MAGIC) + 32
    if len(raw) < head or not raw.startswith(MAGIC):
        raise CheckpointError(f"checkpoint {path}: not a savn checkpoint (bad header)")
    digest, data = raw[len(MAGIC) : head], raw[head:]
    if hashlib.sha256(data).digest() != digest:
        raise CheckpointError(
            f"checkpoint {path}: checksum mismatch ({len(data)} bytes of payload): truncated "
            "or corrupt"
        )
    try:
        obj = torch.load(io.BytesIO(data), map_location=map_location, weights_only=False)
    except Exception as e:  # a payload that hashes right but does not unpickle
        raise CheckpointError(f"checkpoint {path}: cannot be read: {e}") from None
    if not isinstance(obj, dict):
        raise CheckpointError(f"checkpoint {path}: expected a dict payload")
    return obj
