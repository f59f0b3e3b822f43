"""Shipped experiment presets (TOML files beside this module); ``hil list`` shows them."""

from __future__ import annotations

from pathlib import Path

PRESET_DIR = Path(__file__).parent


def presets() -> dict[str, Path]:
    """Preset name (file stem) -> path."""
    return {p.stem: p for p in sorted(PRESET_DIR.glob("*.toml"))}
