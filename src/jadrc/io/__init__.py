"""Outputs: atomic files (``files``), figures (``plotting``), reports (``reports``) and
progress lines (``progress``)."""
