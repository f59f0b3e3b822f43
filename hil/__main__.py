"""``python -m hil``: the ``hil`` command (guarded: Dask's spawned workers import this module)."""

import sys

from hil.cli import main

if __name__ == "__main__":
    sys.exit(main())
