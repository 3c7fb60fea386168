"""Prints the Python requirements of savn (runtime + the `dev` extra) from pyproject.toml, one
per line, for the Makefile's install step (pyproject is the one list of dependencies)."""

import sys
import tomllib
from pathlib import Path

meta = tomllib.loads((Path(__file__).resolve().parents[1] / "pyproject.toml").read_text())
proj = meta["project"]
reqs = list(proj["dependencies"])
for extra in sys.argv[1:]:
    reqs += proj["optional-dependencies"][extra]
print("\n".join(reqs))
