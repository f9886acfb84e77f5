"""Exceptions raised by femsand.

Every error femsand raises on purpose derives from :class:`FemsandError`, so a
script can catch them all at once.  Input problems are also ``ValueError``s.
"""

from __future__ import annotations


class FemsandError(Exception):
    """Base class of all femsand errors."""


class InputError(FemsandError, ValueError):
    """Invalid user input: a mesh, boundary specification, parameter or source."""


class MeshError(InputError):
    """A mesh that femsand cannot use (wrong cell type, unreadable, degenerate)."""


class BoundaryError(InputError):
    """A boundary specification that does not split the boundary into open and wall parts."""


class ConvergenceError(FemsandError, RuntimeError):
    """An iterative solver stopped before reaching its tolerance.

    Attributes
    ----------
    residual : float
        The (relative) residual reached when the solver stopped.
    iterations : int
        Iterations performed.
    """

    def __init__(self, message: str, residual: float = float("nan"), iterations: int = 0):
        super().__init__(message)
        self.residual = residual
        self.iterations = iterations


class OutputError(FemsandError, OSError):
    """An output file could not be written during a run (a full disk, a read-only or
    vanished folder).  The message names the file, the reason, and what was kept: the
    last complete VTU / PVD / CSV frame and the checkpoint to resume from.

    Attributes
    ----------
    path : str
        The file whose write failed.
    reason : str
        The operating system's reason ("No space left on device", ...).
    """

    def __init__(self, message: str, path: str = "", reason: str = ""):
        super().__init__(message)
        self.path, self.reason = path, reason or message

    def __str__(self) -> str:
        return self.args[0]


class Interrupted(KeyboardInterrupt):
    """A run stopped by SIGINT (Ctrl-C) or SIGTERM (a batch scheduler's stop request).

    The run's checkpoint, if it has one, holds the last complete step when this is
    raised.  It derives from :class:`KeyboardInterrupt` so that ``except Exception``
    does not swallow a request to stop.

    Attributes
    ----------
    signal : str
        ``"SIGINT"`` or ``"SIGTERM"``.
    t : float
        Time of the last complete step.
    steps : int
        Steps completed (accepted) by then.
    checkpoint : str or None
        The checkpoint to resume from (it holds that step unless the message says it
        could not be written), or None when the run had none.
    """

    def __init__(self, signal: str, t: float = 0.0, steps: int = 0, checkpoint=None, kept=""):
        self.signal, self.t, self.steps = signal, t, steps
        self.checkpoint = None if checkpoint is None else str(checkpoint)
        super().__init__(
            f"stopped by {signal} after {steps} steps (t = {t:.6g}); kept: "
            + (kept or "nothing (no output or checkpoint was requested)")
        )

    @property
    def exit_status(self) -> int:
        """The conventional shell status of the signal: 130 (SIGINT), 143 (SIGTERM)."""
        return 143 if self.signal == "SIGTERM" else 130
