"""Ctrl-C that is never lost.

Python runs a signal handler between two bytecodes of whatever the main thread is executing.  When
that is a garbage-collector callback (JAX registers one), a ``__del__`` or a weakref callback, the
``KeyboardInterrupt`` it raises is reported as "Exception ignored in ..." and dropped: the command
went on as if Ctrl-C had never been pressed.  :func:`sigint_remembered` (the command line installs
it) makes SIGINT raise ``KeyboardInterrupt`` as Python's default handler does and also remember
that it came; :func:`check` (called by every progress update, i.e. once per tuning iteration and
per sweep chunk) raises it again if it was dropped.  Outside the context nothing changes.
"""

from __future__ import annotations

import signal
import threading
from contextlib import contextmanager

__all__ = ["check", "requested", "sigint_remembered"]

_requested = False


def _handler(signum, frame):
    global _requested
    _requested = True
    raise KeyboardInterrupt


def requested() -> bool:
    """Whether a SIGINT came while :func:`sigint_remembered` was active."""
    return _requested


def check() -> None:
    """Raise ``KeyboardInterrupt`` if a SIGINT came (once stopped, every later check stops too)."""
    if _requested:
        raise KeyboardInterrupt


@contextmanager
def sigint_remembered():
    """Within the block, SIGINT raises ``KeyboardInterrupt`` and is remembered (:func:`check`).

    Only where Python's default handler is installed, in the main thread: a process that ignores
    SIGINT (``nohup``, some test runners) or installed its own handler keeps it."""
    global _requested
    if (threading.current_thread() is not threading.main_thread()
            or signal.getsignal(signal.SIGINT) is not signal.default_int_handler):
        yield
        return
    _requested = False
    signal.signal(signal.SIGINT, _handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, signal.default_int_handler)
        _requested = False
