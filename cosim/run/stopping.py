"""SIGINT, SIGTERM and SIGHUP turned into a callback for the time of a `with` block.

Signals are only caught in the main thread (elsewhere, e.g. in a Dask worker, they are
left alone), and the previous handlers come back at the end of the block.
"""
from __future__ import annotations

import signal
import threading
from collections.abc import Callable

# What a terminal (Ctrl-C, a hang-up) or a service manager sends a whole process group.
STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)


class SignalTrap:
    """`with SignalTrap(on_signal):` calls on_signal(signum) for STOP_SIGNALS.

    keep_ignored: a signal that is ignored when the block starts (Ctrl-C of a background
    job, a hang-up under nohup) stays ignored."""

    def __init__(self, on_signal: Callable[[int], None], keep_ignored: bool = True):
        self.on_signal, self.keep_ignored = on_signal, keep_ignored
        self.previous: dict = {}

    def __enter__(self) -> "SignalTrap":
        if threading.current_thread() is threading.main_thread():
            for sig in STOP_SIGNALS:
                if self.keep_ignored and signal.getsignal(sig) is signal.SIG_IGN:
                    continue
                try:
                    self.previous[sig] = signal.signal(sig, lambda s, f: self.on_signal(s))
                except (ValueError, OSError):
                    pass
        return self

    def __exit__(self, *exc) -> bool:
        for sig, handler in self.previous.items():
            signal.signal(sig, handler)
        return False
