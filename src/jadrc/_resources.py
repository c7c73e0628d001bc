"""Sizes checked before the work: the memory this machine has free, and readable byte counts."""

from __future__ import annotations

import os


def available_memory() -> int | None:
    """Bytes of memory available to a new allocation (``MemAvailable``), or None if unknown."""
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    try:
        return os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (AttributeError, ValueError, OSError):
        return None


def human_bytes(n: float) -> str:
    for unit in ("B", "kB", "MB", "GB", "TB"):
        if abs(n) < 1000 or unit == "TB":
            return f"{n:.3g} {unit}"
        n /= 1000.0
    return f"{n:.3g} TB"  # pragma: no cover


def check_fits(what: str, need: int, way_out: str, *, fraction: float = 0.8):
    """Raise a ValueError when ``need`` bytes exceed ``fraction`` of the available memory."""
    avail = available_memory()
    if avail is not None and need > fraction * avail:
        raise ValueError(f"{what} needs about {human_bytes(need)} of memory but "
                         f"{human_bytes(avail)} are available: {way_out}")
