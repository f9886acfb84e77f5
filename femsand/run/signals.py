"""Stop requests during a run: SIGINT (Ctrl-C) and SIGTERM (what batch schedulers send
before they kill a job).

While a run is active the engine handles both signals itself.  A signal that arrives
during a step abandons that step at once (its partial work is of no use); a signal
that arrives while the engine records a step or writes its output is deferred until
that bookkeeping is complete, so that the state, the history and the files on disk
always describe the same last complete step.  The engine then writes its checkpoint
and raises :class:`~femsand.errors.Interrupted`.  A second signal while one is
deferred stops at once.  Outside the main thread (where Python cannot install signal
handlers) the default behaviour is left alone.  A signal that arrives after the last
step, while the run closes, is delivered again to the handler that was there before
the run (by default: SIGTERM ends the process, SIGINT raises KeyboardInterrupt).
"""

from __future__ import annotations

import contextlib
import signal
import threading
from collections.abc import Iterator

from femsand.errors import Interrupted

__all__ = ["StopRequests"]

_NAMES = {signal.SIGINT: "SIGINT", signal.SIGTERM: "SIGTERM"}


class _Stop(BaseException):
    """Raised by the handler; the engine turns it into :class:`Interrupted`."""

    def __init__(self, name: str):
        super().__init__(name)
        self.name = name


class StopRequests:
    """Handlers of SIGINT and SIGTERM for the duration of a run (a context manager).

    ``interruptible()`` marks the stretches (a model's step) where a signal stops the
    run at once; elsewhere it is deferred to the next :meth:`check`.
    """

    def __init__(self) -> None:
        self.pending: str | None = None
        self._armed = False
        self._previous: dict = {}

    def _handler(self, signum, frame) -> None:
        name = _NAMES.get(signum, str(signum))
        if self._armed or self.pending is not None:
            self._armed = False
            raise _Stop(name)
        self.pending = name

    def __enter__(self) -> StopRequests:
        if threading.current_thread() is threading.main_thread():
            for s in _NAMES:
                self._previous[s] = signal.signal(s, self._handler)
        return self

    def __exit__(self, *exc) -> None:
        for s, h in self._previous.items():
            signal.signal(s, h)
        self._previous.clear()
        if self.pending is not None:  # came after the last check: not to be lost
            name, self.pending = self.pending, None
            signal.raise_signal(next(s for s, n in _NAMES.items() if n == name))

    @contextlib.contextmanager
    def interruptible(self) -> Iterator[None]:
        """A stretch a signal may cut short (raises at once inside it)."""
        self.check()
        self._armed = True
        try:
            yield
        finally:
            self._armed = False

    def check(self) -> None:
        """Raise for a deferred signal."""
        if self.pending is not None:
            name, self.pending = self.pending, None
            raise _Stop(name)


def is_stop(exc: BaseException) -> str | None:
    """The signal name if ``exc`` is a stop request (or a plain KeyboardInterrupt)."""
    if isinstance(exc, _Stop):
        return exc.name
    if isinstance(exc, Interrupted):
        return exc.signal
    if isinstance(exc, KeyboardInterrupt):
        return "SIGINT"
    return None
