"""Trackers: what happens after every accepted step of a run.

Each tracker has ``start(run)``, ``after_step(run, outcome)`` and ``close()``; the
engine (:func:`femsand.run.engine.run_model`) calls them in order.  ``run`` is the
engine's :class:`~femsand.run.engine.RunState` (time, state, history, model).
"""

from __future__ import annotations

from femsand.io.history import write_history_csv
from femsand.io.vtk import SeriesWriter

__all__ = ["SeriesTracker", "CheckpointTracker", "ProgressTracker", "CallbackTracker"]


class SeriesTracker:
    """The VTU / PVD series (one frame per accepted step, ``t = 0`` included) and the
    history CSV next to the PVD, both rewritten atomically after every step."""

    def __init__(self, prefix, mesh, entries=None) -> None:
        self.writer = SeriesWriter(prefix, mesh.p, mesh.t, entries=entries)
        self.csv = self.writer.pvd.with_suffix(".csv")
        self.csv_t: float | None = None  # last time the history CSV on disk reaches

    @property
    def entries(self):
        return self.writer.entries

    @property
    def pvd(self) -> str:
        return str(self.writer.pvd)

    def start(self, run) -> None:
        # a fresh run, or one cut between its last step and that step's frame
        if len(self.writer.entries) < run.history.accepted + 1:
            self.writer.write(run.t, *run.model.fields(run.state))

    def after_step(self, run, outcome) -> None:
        self.writer.write(run.t, *run.model.fields(run.state, outcome))
        write_history_csv(self.csv, run.history.table(run.model.history_columns))
        self.csv_t = run.t

    def kept(self) -> str:
        """What the series on disk holds (for the message of a failed write)."""
        w = self.writer
        n = w.listed
        text = f"{w.pvd} lists {n} frame{'' if n == 1 else 's'}" + (
            f" up to t = {w.entries[n - 1][0]:.6g}" if n else ""
        )
        if self.csv_t is not None:
            text += f", {self.csv} reaches t = {self.csv_t:.6g}"
        return text

    def close(self) -> None:
        pass


class CheckpointTracker:
    """A checkpoint every ``every`` accepted steps and at the end (the engine also
    writes one on Ctrl-C and before it raises a solver error)."""

    def __init__(self, path, every: int):
        self.path, self.every = path, every

    def start(self, run) -> None:
        pass

    def after_step(self, run, outcome) -> None:
        if run.history.accepted % self.every == 0 or run.finished:
            run.save(self.path)

    def close(self) -> None:
        pass


class ProgressTracker:
    """A tqdm progress bar over model time (time, step size, iterations, balance error),
    or nothing when ``enabled`` is False."""

    def __init__(self, t_end: float, enabled: bool, desc: str = "femsand"):
        self.bar = None
        if enabled:
            from tqdm.auto import tqdm

            self.bar = tqdm(
                total=float(t_end),
                desc=desc,
                unit="t",
                leave=True,
                bar_format="{l_bar}{bar}| t={n:.4g}/{total:.4g} [{elapsed}<{remaining}]{postfix}",
            )
        self.t = 0.0

    def _move(self, t: float, **info) -> None:
        if self.bar is not None:
            self.bar.update(t - self.t)
            if info:
                self.bar.set_postfix(info, refresh=False)
        self.t = t

    def start(self, run) -> None:
        self._move(run.t)

    def after_step(self, run, outcome) -> None:
        self._move(
            run.t,
            dt=f"{run.history.steps['step_sizes'][-1]:.3g}",
            it=outcome.iterations,
            balance=f"{run.history.balance():.1e}",
        )

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


class CallbackTracker:
    """Calls ``fn(t, *model.callback_args(state))`` after every accepted step."""

    def __init__(self, fn):
        self.fn = fn

    def start(self, run) -> None:
        pass

    def after_step(self, run, outcome) -> None:
        self.fn(run.t, *run.model.callback_args(run.state))

    def close(self) -> None:
        pass
