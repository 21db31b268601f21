"""The installed versions of the packages whose releases change this package's numbers.

Recorded beside the machine description in `results.json` (glk-bench) and in the benchmark
JSON, so a figure can be traced to the library set that made it.
"""

from __future__ import annotations

import platform
from importlib import metadata

__all__ = ["TRACKED_PACKAGES", "installed_versions", "machine"]

TRACKED_PACKAGES: tuple[str, ...] = (
    "glk-env",
    "numpy",
    "scipy",
    "numba",
    "pandas",
    "gymnasium",
    "highway-env",
    "stable-baselines3",
    "torch",
)
"""Distributions named in `installed_versions` (their PyPI names)."""


def installed_versions(packages: tuple[str, ...] = TRACKED_PACKAGES) -> dict[str, str | None]:
    """`{distribution: version}` as installed, None for one that is not installed.

    Read from the installed metadata: nothing is imported, so asking costs no torch start-up.
    """
    out: dict[str, str | None] = {}
    for name in packages:
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = None
    return out


def machine() -> dict[str, object]:
    """Python, platform and processor of this machine, and the core count."""
    import os

    return {
        "python": platform.python_version(),
        "platform": platform.platform(),
        "processor": platform.processor() or platform.machine(),
        "cpus": os.cpu_count(),
    }
