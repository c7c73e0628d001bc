"""Outputs: atomic files (``files``), figures (``plotting``), reports (``reports``) and
progress lines (``progress``); :func:`enable_cache` keeps compiled programs on disk, as the
command line does."""

from .xla_cache import enable_cache as enable_cache

__all__ = ["enable_cache"]
