"""The step schedule of a run: the times steps must land on, and the step-size control.

A run advances from mark to mark: the fixed-step grid (``dt`` given), the event times,
the ``save_at`` times and ``t_end``.  Between marks the step size is either the fixed
``dt`` or chosen by :class:`AdaptiveSteps` from the model's local error estimate.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from femsand.errors import InputError

__all__ = ["time_grid", "with_event_times", "Schedule", "FixedSteps", "AdaptiveSteps"]


def _positive(name: str, v) -> float:
    if (
        not isinstance(v, (int, float, np.floating, np.integer))
        or isinstance(v, bool)
        or not math.isfinite(v)
        or v <= 0
    ):
        raise InputError(f"{name} must be a positive finite number, got {v!r}")
    return float(v)


def time_grid(t_end: float, dt: float) -> np.ndarray:
    """Times ``0, dt, 2 dt, ..., t_end``; the last step is shortened to end at ``t_end``.

    Raises
    ------
    InputError
        If ``t_end`` or ``dt`` is not a positive finite number.

    Examples
    --------
    >>> time_grid(1.0, 0.375).tolist()
    [0.0, 0.375, 0.75, 1.0]
    """
    t_end, dt = _positive("t_end", t_end), _positive("dt", dt)
    n = max(1, math.ceil(t_end / dt - 1e-9))
    times = np.arange(n + 1) * dt
    times[-1] = t_end
    if n > 1 and times[-1] - times[-2] < 1e-9 * dt:
        times = np.delete(times, -2)
    return times


def with_event_times(times: np.ndarray, events) -> np.ndarray:
    """The step sequence ``times`` with every event time inside ``(0, t_end)`` added."""
    extra = [e.time for e in events if 0 < e.time < times[-1]]
    allt = np.unique(np.concatenate((times, extra)))
    # drop steps shorter than 1e-9 of the step size that an event time would create
    keep = np.concatenate(([True], np.diff(allt) > 1e-9 * max(np.diff(times).max(), 1e-300)))
    return allt[keep]


@dataclass
class Schedule:
    """The marks of a run: every time a step must end exactly on.

    Parameters
    ----------
    marks : ndarray
        Increasing times in ``(0, t_end]``, the last one ``t_end``.
    save_at : ndarray
        The marks at which the state is kept in ``result.snapshots``.
    dt : float or None
        The fixed step, or None for adaptive steps.
    """

    marks: np.ndarray
    save_at: np.ndarray
    dt: float | None

    @classmethod
    def build(cls, t_end: float, dt: float | None, events=(), save_at=()) -> Schedule:
        """Marks from a fixed-step grid (or just ``t_end``), event and save times.

        Raises
        ------
        InputError
            For a non-positive ``t_end`` or ``dt``, or ``save_at`` times outside
            ``(0, t_end]``.
        """
        grid = time_grid(t_end, dt if dt is not None else t_end)
        t_end = float(grid[-1])
        save = np.unique(np.atleast_1d(np.asarray(save_at, dtype=float)))
        if np.any(~np.isfinite(save)) or np.any(save <= 0) or np.any(save > t_end):
            raise InputError(
                f"save_at times must lie in (0, t_end = {t_end:g}], got {save.tolist()}"
            )
        base = grid if dt is not None else np.array([0.0, t_end])
        marks = with_event_times(np.unique(np.concatenate((base, save))), list(events))
        return cls(marks=marks[1:], save_at=save, dt=None if dt is None else float(dt))

    @property
    def t_end(self) -> float:
        return float(self.marks[-1])

    def index_after(self, t: float) -> int:
        """Index of the first mark later than ``t`` (to round-off)."""
        return int(np.searchsorted(self.marks, t + 1e-12 * self.t_end, side="right"))

    def is_save_time(self, t: float) -> bool:
        return bool(np.any(np.abs(self.save_at - t) <= 1e-12 * self.t_end))

    def continues(self, taken: np.ndarray, dt: float | None) -> str | None:
        """Why a run that took the steps ending at ``taken`` cannot go on under this
        schedule (None when it can).

        It can when the step mode and size agree and every mark up to the last time
        taken was a step end of the earlier run: then the earlier steps are the first
        steps of this schedule and the run continues, to a later ``t_end`` too.
        """
        if (dt is None) != (self.dt is None) or (
            dt is not None and self.dt is not None and not math.isclose(dt, self.dt, rel_tol=1e-12)
        ):
            old = "adaptive" if dt is None else f"dt = {dt:g}"
            new = "adaptive" if self.dt is None else f"dt = {self.dt:g}"
            return f"it was run with {old} steps, not {new}"
        t = float(taken[-1])
        if t > self.t_end * (1 + 1e-12):
            return f"it already reached t = {t:g}, beyond t_end = {self.t_end:g}"
        tol = 1e-12 * self.t_end
        passed = self.marks[self.marks <= t + tol]
        missing = [float(m) for m in passed if np.min(np.abs(taken - m)) > tol]
        if missing:
            return (
                f"no step of it ended at t = {missing[0]:g}, a step end of this run "
                "(t_end, dt, events or save_at differ)"
            )
        return None


@dataclass
class FixedSteps:
    """Steps of size ``dt`` (shorter to land on marks).

    A step the model could not complete is retried with half the size, then the size
    doubles back to ``dt`` over the next steps.
    """

    dt: float
    dt_min: float
    #: no cap after a failed solve (the interface of :class:`AdaptiveSteps`)
    cap: float = math.inf

    def first(self) -> float:
        return self.dt

    def accepted(self, step: float, tau: float, error: float, landed: bool) -> float:
        return min(self.dt, 2.0 * step)

    def rejected(self, tau: float, converged: bool, error: float) -> float:
        return 0.5 * tau


@dataclass
class AdaptiveSteps:
    r"""Step size from the normalised local error estimate ``e`` (accept when ``e <= 1``).

    After an accepted step the size is multiplied by :math:`0.9 / \sqrt{e}`, kept when
    that factor lies in ``[1, 1.2]`` (to reuse the Newton matrix) and limited to
    ``[0.2, 4]``; after a rejection by :math:`\max(0.1, \min(0.5, 0.9/\sqrt e))`, and a
    step whose solver failed is retried with a quarter of the size.  (The square root:
    the estimate of backward Euler's local error is second order in the step.)

    A step whose solver failed also caps the next steps at ``cap_fraction`` of its size;
    the cap relaxes by ``cap_relax`` after every accepted step.  Without it a small
    local error lets the size grow fourfold straight back into the failure (Fig. 3
    case, nu = 0.01: a quarter of the attempts failed their Newton iteration).
    """

    dt0: float
    dt_max: float
    dt_min: float
    cap_fraction: float = 0.8
    cap_relax: float = 1.05
    cap: float = math.inf

    def first(self) -> float:
        return self.dt0

    def accepted(self, step: float, tau: float, error: float, landed: bool) -> float:
        fac = 0.9 / math.sqrt(max(error, 1e-8))
        fac = 1.0 if 1.0 <= fac <= 1.2 else min(4.0, max(0.2, fac))
        # a step cut short to land on a mark does not shrink the next one
        new = min(self.dt_max, max(step, tau) * fac if landed else tau * fac)
        if math.isfinite(self.cap):
            new = min(new, max(self.cap_fraction * self.cap, tau))
            self.cap *= self.cap_relax
        return new

    def rejected(self, tau: float, converged: bool, error: float) -> float:
        if not converged:
            self.cap = tau
            return 0.25 * tau
        return tau * max(0.1, min(0.5, 0.9 / math.sqrt(error)))
