"""Prints Python requirements of savn from pyproject.toml, one per line, for the Makefile's
install steps (pyproject is the one list of dependencies).

`deps.py`: the runtime requirements; `deps.py dev`: plus the `dev` extra; `deps.py --only
ruff`: just the named requirements of the `dev` extra (`make lint` needs only ruff)."""

import re
import sys
import tomllib
from pathlib import Path

meta = tomllib.loads((Path(__file__).resolve().parents[1] / "pyproject.toml").read_text())
proj = meta["project"]
args = sys.argv[1:]
if args[:1] == ["--only"]:
    names = set(args[1:])
    dev = proj["optional-dependencies"]["dev"]
    reqs = [r for r in dev if re.split(r"[<>=!~\[ ]", r, maxsplit=1)[0] in names]
else:
    reqs = list(proj["dependencies"])
    for extra in args:
        reqs += proj["optional-dependencies"][extra]
print("\n".join(reqs))
