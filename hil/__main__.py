"""``python -m hil``: the ``hil`` command (guarded: Dask's spawned workers import this module)."""

from hil.cli import entry

if __name__ == "__main__":
    entry()
