"""Time stepping helpers: the step sequence and the progress display."""

from __future__ import annotations

import math

import numpy as np

from .errors import InputError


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
