"""The cabra version string recorded in provenance attrs (private)."""

from __future__ import annotations

from importlib import metadata

__all__: list[str] = []


def cabra_version() -> str:
    """Installed version of the ``cabra`` distribution, ``"unknown"`` if not installed."""
    try:
        return metadata.version("cabra")
    except metadata.PackageNotFoundError:
        return "unknown"
