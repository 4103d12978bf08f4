"""Ctrl-C / SIGTERM as a flag, for command loops that must finish their work before exiting.

rclpy's own handler shuts the context down the moment the signal arrives, so a loop that is
still publishing or writing a bag fails half way; these loops initialise rclpy without signal
handlers and poll :attr:`StopRequest.requested` instead. Before any such loop exists (a node
executable still importing torch and rclpy), :func:`quiet_keyboard_interrupt` keeps Ctrl-C from
printing a traceback.
"""

import signal
import sys
from types import FrameType, TracebackType
from typing import Any, Optional


class StopRequest:
    """``with StopRequest() as stop: while not stop.requested: ...``; restores handlers on exit."""

    SIGNALS = (signal.SIGINT, signal.SIGTERM)

    def __init__(self) -> None:
        self.requested = False
        self._previous: dict[int, Any] = {}

    def _handle(self, signum: int, frame: Optional[FrameType]) -> None:
        self.requested = True

    def __enter__(self) -> 'StopRequest':
        for sig in self.SIGNALS:
            self._previous[sig] = signal.signal(sig, self._handle)
        return self

    def __exit__(self, exc_type: Optional[type], exc: Optional[BaseException],
                 tb: Optional[TracebackType]) -> None:
        for sig, handler in self._previous.items():
            signal.signal(sig, handler)


def _quiet_hook(previous: Any) -> Any:
    def hook(exc_type: type, exc: BaseException, tb: Optional[TracebackType]) -> None:
        if not issubclass(exc_type, KeyboardInterrupt):
            previous(exc_type, exc, tb)
    hook.quiet_keyboard_interrupt = True  # type: ignore[attr-defined]
    return hook


def quiet_keyboard_interrupt() -> None:
    """Make an uncaught KeyboardInterrupt end the process without a traceback (once per process).

    Python still exits as killed by SIGINT (status 130 in a shell); every other uncaught
    exception is reported as before.
    """
    if not getattr(sys.excepthook, 'quiet_keyboard_interrupt', False):
        sys.excepthook = _quiet_hook(sys.excepthook)
