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


class SolverFallbackWarning(RuntimeWarning):
    """An iterative linear solve missed its tolerance (the message gives the residual
    reached) and femsand solved the system with a direct factorisation instead."""
