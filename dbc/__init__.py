"""The CAN matrix of the rig (the contract between the bench and the target) and its codec.

``rig.dbc`` is the single source of truth; :mod:`dbc.codec` compiles fast encoders and
decoders from it at start-up and :mod:`dbc.busload` computes frame bit lengths and bus load.
"""

from __future__ import annotations

from pathlib import Path

DBC_PATH = Path(__file__).with_name("rig.dbc")

__all__ = ["DBC_PATH"]
