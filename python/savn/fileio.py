"""One way to write a small output file: through a temporary file in the same folder and a
rename, so a crash never leaves a partial file under the final name."""

from __future__ import annotations

import json
import os
from pathlib import Path


def write_text_atomic(path, text: str) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    try:
        tmp.write_text(text)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return path


def write_json(path, obj) -> Path:
    return write_text_atomic(path, json.dumps(obj, indent=2) + "\n")


def write_jsonl(path, rows) -> Path:
    return write_text_atomic(path, "".join(json.dumps(r) + "\n" for r in rows))
