"""How an lkbench process takes a request to stop: Ctrl-C (SIGINT) or a polite kill (SIGTERM).

The first request raises ``KeyboardInterrupt`` where the work stands, so that the run it cuts marks
itself ``interrupted``; later requests are ignored, so that they cannot cut that mark short. A polite
kill often comes twice: ``kill -TERM -PGID`` reaches a sweep's worker and the sweep itself, which, being
interrupted, terminates its worker again. Only while a run trains are requests deferred instead
(:class:`StopAtNextStep`), to let it save where it stands.

Signal handlers belong to the main thread; elsewhere signals keep their own handling.
"""

from __future__ import annotations

import logging
import signal
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

__all__ = ["StopAtNextStep", "interrupt_once_on_stop", "sigterm_interrupts"]

_log = logging.getLogger(__name__)

_stop_asked = False
"""Whether this process has been asked to stop (since :func:`sigterm_interrupts` began)."""


def _interrupt_once(signum: int, frame: Any) -> None:
    global _stop_asked
    if not _stop_asked:
        _stop_asked = True
        raise KeyboardInterrupt


def _in_main_thread() -> bool:
    return threading.current_thread() is threading.main_thread()


@contextmanager
def sigterm_interrupts() -> Iterator[None]:
    """Inside, the first SIGTERM ends the work as Ctrl-C does and later ones are ignored (a command)."""
    global _stop_asked
    if not _in_main_thread():
        yield
        return
    _stop_asked = False
    previous = signal.signal(signal.SIGTERM, _interrupt_once)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


def interrupt_once_on_stop() -> None:
    """For the rest of the process, the first SIGINT or SIGTERM interrupts and later ones are ignored
    (a sweep's worker: Ctrl-C in a terminal reaches it, then the sweep's SIGTERM). A SIGINT that the
    process was started ignoring (a background job's) stays ignored."""
    signal.signal(signal.SIGTERM, _interrupt_once)
    if signal.getsignal(signal.SIGINT) is not signal.SIG_IGN:
        signal.signal(signal.SIGINT, _interrupt_once)


class StopAtNextStep:
    """While training, SIGINT and SIGTERM only ask the run to stop (``requested``) instead of raising
    wherever they land (inside an update, inside the write of a resume point): the run then saves where
    it is and raises ``KeyboardInterrupt`` itself. A second Ctrl-C stops at once. Once asked, the
    process stays asked: a SIGTERM after training is ignored, as the first one's follower."""

    def __init__(self) -> None:
        self.requested = False
        self.previous: dict[int, Any] = {}

    def __enter__(self) -> StopAtNextStep:
        if _in_main_thread():
            self.previous = {sig: signal.signal(sig, self._request) for sig in (signal.SIGINT, signal.SIGTERM)}
        return self

    def _request(self, signum: int, frame: Any) -> None:
        global _stop_asked
        if self.requested and signum == signal.SIGINT:
            raise KeyboardInterrupt
        if not self.requested:
            _log.info("stop asked: saving a resume point at the next step (Ctrl-C again to stop at once)")
        self.requested = _stop_asked = True

    def __exit__(self, *exc: object) -> None:
        for sig, handler in self.previous.items():
            signal.signal(sig, handler)
