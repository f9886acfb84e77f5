"""Exceptions raised by femsand.

Every error femsand raises on purpose derives from :class:`FemsandError`, so a
script can catch them all at once.  Input problems are also ``ValueError`` instances.
"""

from __future__ import annotations

__all__ = [
    "FemsandError",
    "InputError",
    "MeshError",
    "BoundaryError",
    "ConvergenceError",
    "OutputError",
    "Interrupted",
    "CaseError",
    "SweepError",
]


class FemsandError(Exception):
    """Base class of all femsand errors.

    Catch it to handle every error femsand raises on purpose; a stop request
    (:class:`Interrupted`) is deliberately not one of them.

    Examples
    --------
    >>> import femsand as fs
    >>> try:
    ...     fs.DiskSource((0.0, 0.0), radius=0.0)
    ... except fs.FemsandError as err:
    ...     print(type(err).__name__, "-", err)
    InputError - DiskSource radius must be positive and finite, got 0.0
    """


class InputError(FemsandError, ValueError):
    """Invalid user input: a mesh, boundary specification, parameter or source.

    It is also a ``ValueError``, so code written against the standard exceptions
    keeps working.

    Examples
    --------
    A source that would remove material:

    >>> import femsand as fs
    >>> fs.PointSource((0.0, 0.0), rate=-1.0)
    Traceback (most recent call last):
    ...
    femsand.errors.InputError: PointSource rate must be >= 0 (sources only add material), got -1.0
    >>> issubclass(fs.InputError, ValueError)
    True
    """


class MeshError(InputError):
    """A mesh that femsand cannot use (wrong cell type, unreadable, degenerate).

    Examples
    --------
    Two triangles of which one has collapsed onto a line:

    >>> import numpy as np
    >>> from skfem import MeshTri
    >>> import femsand as fs
    >>> p = np.array([[0.0, 1.0, 0.0, 2.0], [0.0, 0.0, 1.0, 0.0]])
    >>> t = np.array([[0, 1], [1, 3], [2, 1]])
    >>> fs.Domain(MeshTri(p, t))
    Traceback (most recent call last):
    ...
    femsand.errors.MeshError: 1 degenerate (zero-area) triangle(s), first is triangle 1
    """


class BoundaryError(InputError):
    """A boundary specification that does not split the boundary into open and wall parts.

    Examples
    --------
    The built-in rectangle names its sides ``left``, ``right``, ``bottom`` and ``top``:

    >>> import femsand as fs
    >>> fs.Domain.rectangle(h=0.5, open="front")
    Traceback (most recent call last):
    ...
    femsand.errors.BoundaryError: unknown boundary group(s) ['front'] for the open part; ...
    """


class CaseError(InputError):
    """An invalid case file; the message names the key path.

    Examples
    --------
    >>> from pathlib import Path
    >>> from femsand.io.case import validate
    >>> case = {"mesh": {"shape": "disk", "h": 0.2}, "model": {"k": -1}, "time": {}}
    >>> validate(case, Path("c.toml"))
    Traceback (most recent call last):
        ...
    femsand.errors.CaseError: [model].k: expected a number > 0, got -1
    """


class SweepError(InputError):
    """A sweep that cannot run: a bad ``--vary`` spec, key path or value, lists of
    unequal length under ``zip``, or an output folder holding another sweep.

    Examples
    --------
    >>> from femsand.run.sweep import parse_vary
    >>> parse_vary(["model.k=0.6,0.8"])
    {'model.k': [0.6, 0.8]}
    >>> parse_vary(["model.k"])
    Traceback (most recent call last):
        ...
    femsand.errors.SweepError: --vary 'model.k': expected KEY=VALUE[,VALUE...], ...
    """


class ConvergenceError(FemsandError, RuntimeError):
    """An iterative solver stopped before reaching its tolerance.

    Attributes
    ----------
    residual : float
        The (relative) residual reached when the solver stopped.
    iterations : int
        Iterations performed.

    Examples
    --------
    One preconditioned conjugate-gradient iteration cannot solve a Poisson problem
    to ``1e-12``; the error says how far the solve got:

    >>> import numpy as np
    >>> import pyamg
    >>> from femsand.solvers.linalg import SPDSolver
    >>> A = pyamg.gallery.poisson((20, 20), format="csr")
    >>> solver = SPDSolver(A, method="amg", rtol=1e-12, maxiter=1)
    >>> solver.solve(np.ones(400))
    Traceback (most recent call last):
    ...
    femsand.errors.ConvergenceError: amg linear solve reached relative residual ...
    >>> try:
    ...     solver.solve(np.ones(400))
    ... except ConvergenceError as err:
    ...     print(err.residual > 1e-12)
    True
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

    Examples
    --------
    >>> import femsand as fs
    >>> err = fs.OutputError(
    ...     "cannot write out/cone/step_0003.vtu: No space left on device",
    ...     path="out/cone/step_0003.vtu",
    ...     reason="No space left on device",
    ... )
    >>> err.path, err.reason
    ('out/cone/step_0003.vtu', 'No space left on device')
    >>> isinstance(err, OSError), isinstance(err, fs.FemsandError)
    (True, True)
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

    Examples
    --------
    >>> import femsand as fs
    >>> stop = fs.Interrupted("SIGTERM", t=0.5, steps=5, checkpoint="run.npz",
    ...                       kept="checkpoint run.npz (t = 0.5)")
    >>> print(stop)
    stopped by SIGTERM after 5 steps (t = 0.5); kept: checkpoint run.npz (t = 0.5)
    >>> stop.exit_status
    143
    >>> isinstance(stop, Exception)
    False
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


class SolverFallbackWarning(RuntimeWarning):
    """An iterative linear solve missed its tolerance (the message gives the residual
    reached) and femsand solved the system with a direct factorisation instead.

    Examples
    --------
    >>> import warnings
    >>> import femsand as fs
    >>> with warnings.catch_warnings(record=True) as caught:
    ...     warnings.simplefilter("always")
    ...     warnings.warn("GMRES reached 3e-5, not 1e-8: SuperLU", fs.SolverFallbackWarning)
    >>> issubclass(caught[0].category, RuntimeWarning)
    True
    """
