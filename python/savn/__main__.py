"""`python -m savn ...`, the same as the `savn` command (and what `torchrun -m savn` runs)."""

import sys

from savn.cli import main

if __name__ == "__main__":
    sys.exit(main())
