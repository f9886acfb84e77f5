"""Time stepping helpers: the step sequence and the progress display."""

from __future__ import annotations

import math

import numpy as np

from dataclasses import dataclass
from typing import Any

from femsand.errors import InputError

#: Marks an :class:`Event` field that leaves the model unchanged.
KEEP: Any = "keep"


@dataclass(frozen=True)
class Event:
    """A change of the model at time ``time``: an avalanche trigger or a source switch.

    The step that starts at ``time`` projects onto the new admissible set, i.e. the
    pile slides instantaneously to the nearest admissible surface (Prigozhin 1994;
    Evans, Feldman and Gariepy 1997), and the output after that step shows the jump.

    Parameters
    ----------
    time : float
        When the change happens (``> 0``); it is added to the step sequence.
    k : float, array or callable, optional
        New tangent of the angle of repose (e.g. a drop after wetting or vibration).
    open, wall : boundary specifications, optional
        New open / wall parts (as for :class:`~femsand.mesh.domain.Domain`); e.g.
        ``open="all"`` when a retaining wall is removed.
    source : Source or anything ``as_source`` takes, optional
        New source (``None`` switches every source off).
    """

    time: float
    k: Any = KEEP
    open: Any = KEEP
    wall: Any = KEEP
    source: Any = KEEP

    def __post_init__(self):
        if not isinstance(self.time, (int, float, np.floating)) or not math.isfinite(self.time) \
                or self.time <= 0:
            raise InputError(f"event time must be a positive finite number, got {self.time!r}")


def with_event_times(times: np.ndarray, events: list[Event]) -> np.ndarray:
    """The step sequence ``times`` with every event time inside ``(0, t_end)`` added."""
    extra = [e.time for e in events if 0 < e.time < times[-1]]
    allt = np.unique(np.concatenate((times, extra)))
    # drop steps shorter than 1e-9 of the step size that an event time would create
    keep = np.concatenate(([True], np.diff(allt) > 1e-9 * max(np.diff(times).max(), 1e-300)))
    return allt[keep]


def time_grid(t_end: float, dt: float) -> np.ndarray:
    """Times ``0, dt, 2 dt, ..., t_end``; the last step is shortened to end at ``t_end``.

    Raises
    ------
    InputError
        If ``t_end`` or ``dt`` is not a positive finite number.
    """
    for name, v in (("t_end", t_end), ("dt", dt)):
        if not isinstance(v, (int, float, np.floating, np.integer)) or isinstance(v, bool) \
                or not math.isfinite(v) or v <= 0:
            raise InputError(f"{name} must be a positive finite number, got {v!r}")
    n = max(1, math.ceil(t_end / dt - 1e-9))
    times = np.arange(n + 1) * float(dt)
    times[-1] = float(t_end)
    if n > 1 and times[-1] - times[-2] < 1e-9 * dt:
        times = np.delete(times, -2)
    return times


class Progress:
    """A tqdm progress bar over model time, or nothing when ``enabled`` is False."""

    def __init__(self, t_end: float, enabled: bool, desc: str = "femsand"):
        self.bar = None
        if enabled:
            from tqdm.auto import tqdm

            self.bar = tqdm(total=float(t_end), desc=desc, unit="t", leave=True,
                            bar_format="{l_bar}{bar}| t={n:.4g}/{total:.4g} [{elapsed}<{remaining}]{postfix}")
        self.t = 0.0

    def update(self, t: float, **info) -> None:
        if self.bar is not None:
            self.bar.update(t - self.t)
            self.bar.set_postfix(info, refresh=False)
        self.t = t

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()
