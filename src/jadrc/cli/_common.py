"""Exit codes of the command line and the output directory of a command.

:class:`OutDir` checks ``--out`` *before* the work (a file, or a directory that cannot be
created or written, is a bad input at once, not after minutes of computing), and after the work
says which earlier outputs were replaced and removes the command's stale outputs (e.g. figures
of an earlier run when this one has ``--no-figures``), so that a directory never mixes two runs.
"""

from __future__ import annotations

import fnmatch
import os
import sys
import tempfile
from pathlib import Path

EXIT_BAD_INPUT = 2
EXIT_DIVERGED = 3
EXIT_FAILED = 4  # the work ran but its answer is not usable (all runs diverged, a poor fit)

#: every file a command may write into ``--out`` (glob patterns)
OUTPUTS = {
    "simulate": ("trajectories.npz", "metrics.json", "response.png", "estimation_errors.png"),
    "autotune": ("result.json", "report.md", "loss.png", "tradeoff.png", "responses.png",
                 "responses.*.png",
                 "robustness.png", "rate.png", "*.interrupted.*", "spec.toml", "identify.json",
                 "fit.png"),
    "sweep": ("variations.csv", "summary.json", "heatmap_*.png", "histograms.png",
              "trajectories.npz", "extremes.png"),
    "identify": ("identify.json", "controller.toml", "fit.png"),
}


class OutDir:
    """The ``--out`` directory of ``command`` (see module)."""

    def __init__(self, path, command: str):
        self.path = Path(path)
        self.command = command
        if self.path.exists() and not self.path.is_dir():
            raise ValueError(f"--out {self.path}: is a file, not a directory; name a directory "
                             "(it is created if missing)")
        try:
            self.path.mkdir(parents=True, exist_ok=True)
            fd, probe = tempfile.mkstemp(dir=self.path, prefix=".jadrc-probe.")
            os.close(fd)
            os.unlink(probe)
        except OSError as e:
            raise ValueError(f"--out {self.path}: cannot write there ({e.strerror or e}); "
                             "name a writable directory") from None
        self.before = {p.name: _stamp(p) for p in self._ours()}

    def _ours(self):
        pats = OUTPUTS[self.command]
        return [p for p in self.path.iterdir()
                if p.is_file() and any(fnmatch.fnmatch(p.name, g) for g in pats)]

    def has(self, name: str) -> bool:
        return name in self.before

    def finish(self, *, remove_stale: bool = True, quiet: bool = False) -> list[str]:
        """After the outputs are written: remove the command's earlier outputs that this run did
        not rewrite (``remove_stale``) and say what was replaced; returns the removed names."""
        replaced, stale = [], []
        for p in self._ours():
            if p.name not in self.before:
                continue
            if _stamp(p) == self.before[p.name]:
                stale.append(p)
            else:
                replaced.append(p.name)
        removed = []
        if remove_stale:
            for p in stale:
                p.unlink(missing_ok=True)
                removed.append(p.name)
        parts = []
        if replaced:
            parts.append(f"replaced the earlier {', '.join(sorted(replaced))}")
        if removed:
            parts.append(f"removed {', '.join(sorted(removed))} left by an earlier run")
        if parts and not quiet:
            print(f"jadrc: {self.path}/: {'; '.join(parts)}", file=sys.stderr)
        return removed


def _stamp(p: Path):
    st = p.stat()
    return (st.st_ino, st.st_mtime_ns, st.st_size)
