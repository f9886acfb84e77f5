r"""The run engine: one time loop for every model.

The engine owns the schedule (fixed or adaptive steps, marks from ``save_at`` and
events), the events, checkpoints with resume (to a later ``t_end`` too) and Ctrl-C,
and the trackers (VTU / PVD series, history CSV, checkpoint, progress bar, user
callback).  A model supplies its state, one step, its output fields and its record:

``space``, ``domain``, ``h0``
    The P1 space, the domain at ``t = 0`` and the support.
``name`` : str
    Label of the progress bar.
``adaptive`` : bool
    Whether ``advance(..., estimate=True)`` gives a local error estimate
    (adaptive steps need it).
``history_columns`` : tuple of str
    Keys of ``record`` that go into the history CSV besides the volume.
``initial_configuration`` : Configuration
    Boundary parts, ``k`` and source at ``t = 0``.
``check_configuration(cfg, when)``, ``configure(cfg)``
    Validate a configuration (raise :class:`~femsand.errors.InputError`) and switch
    to it (events, and back to the initial one after the run).
``begin_run()``
    Forget what earlier runs left (warm starts, reused factorisations).
``initial_state() -> dict``
    The state at ``t = 0`` (arrays by name, ``"h"`` among them).
``advance(state, t, dt, estimate) -> StepOutcome``
    One step.  A failure the engine may retry with a smaller step is returned as
    ``converged=False``; a failure it may not is raised as
    :class:`~femsand.errors.ConvergenceError`.
``record(state) -> dict``
    Diagnostics of a time level: ``volume``, ``stored_volume``, ``max_slope_ratio``
    and the model's own.
``fields(state, outcome=None) -> (point_data, cell_data)``
    What each VTU frame holds.
``callback_args(state)``, ``snapshot(state)``
    What a user callback receives after ``t`` and what ``save_at`` keeps after ``t``.
``solver_memory() -> dict``, ``restore_solver_memory(d)``
    Arrays a checkpoint keeps so that a resumed run repeats the uninterrupted one.
``make_result(**run) -> RunResult``
    The model's result from the engine's record.

Mass balance: every step reports the volume its sources delivered (``inflow``) and the
volume that left through each node of the open boundary (``outflow``); the engine
accumulates both, in total and per open boundary part.
"""

from __future__ import annotations

import contextlib
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol, cast, runtime_checkable

import numpy as np

from femsand.errors import ConvergenceError, InputError, Interrupted, OutputError
from femsand.io.checkpoint import load_checkpoint, save_checkpoint
from femsand.io.files import check_writable
from femsand.io.lock import RunLock
from femsand.mesh.domain import open_part_weights
from femsand.run.events import Event, event_configurations
from femsand.run.fingerprint import fingerprint, mismatches
from femsand.run.history import History
from femsand.run.results import RunResult
from femsand.run.schedule import AdaptiveSteps, FixedSteps, Schedule
from femsand.run.signals import StopRequests, is_stop
from femsand.run.trackers import CallbackTracker, CheckpointTracker, ProgressTracker, SeriesTracker

__all__ = ["StepOutcome", "RunState", "run_model", "EngineModel", "ModelProtocol"]


@dataclass
class StepOutcome:
    """What one step attempt of a model returns.

    Attributes
    ----------
    state : dict of str -> ndarray
        The state at the end of the step (ignored when not converged).
    converged : bool
        False when the model could not complete the step (the engine retries it with
        a smaller step).
    error : float
        Normalised local error estimate (accepted when ``<= 1``; NaN if not estimated).
    inflow : float
        Volume the sources delivered during the step.
    outflow : ndarray (N,)
        Volume that left through each open-boundary node during the step.
    iterations, linear_solves, factorizations : int
        Work of the attempt.
    residual : float
        Final residual of the solver (reported when a step fails).
    record : dict of str -> float
        Per-step diagnostics of the model, kept in the result under their names.
    info : dict
        Anything the model's ``fields`` can reuse (e.g. evaluated terms).
    """

    state: dict
    converged: bool = True
    error: float = float("nan")
    inflow: float = 0.0
    outflow: np.ndarray | None = None
    iterations: int = 0
    linear_solves: int = 0
    factorizations: int = 0
    residual: float = float("nan")
    record: dict = field(default_factory=dict)
    info: dict = field(default_factory=dict)


@runtime_checkable
class ModelProtocol(Protocol):
    """The interface the engine runs (see the module notes): what a model of femsand
    provides.  :class:`~femsand.VariationalModel` and :class:`~femsand.BCREModel` are
    two; ``docs/extending.md`` adds a third."""

    space: Any
    domain: Any
    h0: np.ndarray
    name: str
    adaptive: bool
    history_columns: tuple[str, ...]
    initial_configuration: Any

    def check_configuration(self, cfg: Any, when: str) -> None: ...
    def configure(self, cfg: Any) -> None: ...
    def begin_run(self) -> None: ...
    def initial_state(self) -> dict[str, np.ndarray]: ...
    def advance(self, state: dict, t: float, dt: float, estimate: bool = False) -> StepOutcome: ...
    def record(self, state: dict) -> dict[str, float]: ...
    def fields(self, state: dict, outcome: StepOutcome | None = None) -> tuple[dict, dict]: ...
    def callback_args(self, state: dict) -> tuple: ...
    def snapshot(self, state: dict) -> Any: ...
    def solver_memory(self) -> dict[str, np.ndarray]: ...
    def restore_solver_memory(self, memory: dict) -> None: ...
    def make_result(self, **run: Any) -> RunResult: ...


@dataclass
class RunState:
    """Where a run stands: what the trackers see and what a checkpoint keeps."""

    model: ModelProtocol
    schedule: Schedule
    state: dict
    history: History
    step: float
    #: the step-size cap of adaptive steps after a failed solve (inf: none)
    step_cap: float = math.inf
    snapshots: list = field(default_factory=list)
    series: SeriesTracker | None = None
    finished: bool = False
    fingerprint: dict = field(default_factory=dict)
    #: (time, accepted steps, path) of the last checkpoint written
    saved: tuple | None = None
    #: the model's solver memory after the last complete step (a step abandoned or
    #: failed half-way may have moved the model's own on)
    memory: dict = field(default_factory=dict)

    @property
    def t(self) -> float:
        return self.history.t

    def save(self, path) -> None:
        """Write a checkpoint of the last complete step (atomically)."""
        data = {
            **self.fingerprint,
            "model": np.array(type(self.model).__name__),
            "t": self.t,
            "step": self.step,
            "step_cap": self.step_cap,
            "dt": np.nan if self.schedule.dt is None else self.schedule.dt,
        }
        data.update({f"state:{k}": v for k, v in self.state.items()})
        data.update({f"memory:{k}": v for k, v in self.memory.items()})
        data.update(self.history.to_arrays())
        if self.snapshots:
            data["snap:t"] = np.array([s[0] for s in self.snapshots])
            for i in range(1, len(self.snapshots[0])):
                data[f"snap:{i}"] = np.array([s[i] for s in self.snapshots])
        if self.series is not None:  # the frames of the time levels recorded only
            entries = self.series.entries[: self.history.accepted + 1]
            data["pvd_times"] = np.array([e[0] for e in entries])
            data["pvd_files"] = np.array([e[1] for e in entries], dtype=str)
        save_checkpoint(path, data)
        self.saved = (self.t, self.history.accepted, str(path))

    def try_save(self, path) -> str | None:
        """:meth:`save`, reporting a failure to write (a full disk) instead of raising."""
        try:
            self.save(path)
        except OSError as exc:
            reason = getattr(exc, "reason", None) or exc.strerror or str(exc)
            return (
                f"updating the checkpoint {path} to step {self.history.accepted} failed ({reason})"
            )
        return None

    def kept(self) -> str:
        """What the files on disk hold: the series, the history CSV, the checkpoint."""
        parts = []
        if self.series is not None:
            parts.append(self.series.kept())
        if self.saved is not None:
            t, n, path = self.saved
            parts.append(f"the checkpoint {path} holds step {n} (t = {t:.6g})")
        return "; ".join(parts) if parts else "no output or checkpoint was requested"


def _restore(path, model, schedule: Schedule, parts: list[str], fresh: dict, prints: dict):
    """History, state, snapshots, step size, solver memory and series entries of a
    checkpoint, checked against the model (its fingerprint) and the schedule."""
    d = load_checkpoint(path)
    if "model" not in d or str(d["model"]) != type(model).__name__:
        what = str(d["model"]) if "model" in d else "another program"
        raise InputError(f"checkpoint {path} was written by {what}, not {type(model).__name__}")
    differ = mismatches(d, prints)
    if differ:
        raise InputError(
            f"checkpoint {path} was written for another {', '.join(differ)} than this "
            f"{type(model).__name__} has; resume with the model that wrote it"
        )
    state = {k[6:]: v for k, v in d.items() if k.startswith("state:")}
    for k, v in fresh.items():
        if k not in state or state[k].shape != v.shape:
            got = state[k].shape if k in state else "nothing"
            raise InputError(
                f"checkpoint {path} was written for another mesh ({k!r} has "
                f"shape {got}, this model's {v.shape})"
            )
    history = History.from_arrays(d)
    if history.parts != parts:
        raise InputError(
            f"checkpoint {path} has other open boundary parts {history.parts}, this run {parts}"
        )
    dt = None if np.isnan(d["dt"]) else float(d["dt"])
    why = schedule.continues(np.asarray(history.levels["times"]), dt)
    if why:
        raise InputError(
            f"checkpoint {path} was written for other times: {why}; resume "
            "with the same dt, events and save_at (t_end may be later)"
        )
    snapshots = []
    if "snap:t" in d:
        cols = [d["snap:t"].tolist()]
        while f"snap:{len(cols)}" in d:
            cols.append(list(d[f"snap:{len(cols)}"]))
        snapshots = [tuple(s) for s in zip(*cols)]
    memory = {k[7:]: v for k, v in d.items() if k.startswith("memory:")}
    entries = (
        list(zip(d["pvd_times"].tolist(), d["pvd_files"].tolist())) if "pvd_files" in d else None
    )
    cap = float(d["step_cap"]) if "step_cap" in d else math.inf
    return state, history, snapshots, (float(d["step"]), cap), memory, entries


def _positive_int(v, name: str) -> int:
    if isinstance(v, bool) or int(v) != v or v < 1:
        raise InputError(f"{name} must be a positive integer, got {v!r}")
    return int(v)


def run_model(
    model: ModelProtocol,
    t_end: float,
    dt: float | None = None,
    *,
    output: str | None = None,
    progress: bool = False,
    callback=None,
    events=None,
    save_at=(),
    checkpoint: str | None = None,
    checkpoint_every: int = 10,
    resume: str | None = None,
    dt0: float | None = None,
    dt_max: float | None = None,
):
    """Integrate ``model`` from its initial state (or a checkpoint) to ``t_end``.

    Parameters
    ----------
    model
        A model with the interface described in :mod:`femsand.run.engine`.
    t_end : float
        Final time.
    dt : float, optional
        Fixed step (shortened to land on ``t_end``, event and ``save_at`` times).  None:
        adaptive steps from the model's error estimate (``model.adaptive``).
    output : str, optional
        Prefix of the VTK series: ``"out/run"`` writes ``out/run.pvd``, one VTU per
        accepted step (``t = 0`` included) in ``out/run/`` and ``out/run.csv``.
    progress : bool
        Show a progress bar.
    callback : callable, optional
        Called as ``callback(t, *model.callback_args(state))`` after every step.
    events : sequence of Event, optional
        Changes of ``k``, of the open / wall parts or of the source during the run.
    save_at : sequence of float
        Times the steps land on exactly; the states there go to ``result.snapshots``.
    checkpoint : str, optional
        ``.npz`` file written every ``checkpoint_every`` accepted steps, at the end, on
        Ctrl-C and before a solver error is raised.
    resume : str, optional
        Checkpoint to continue from: same model, mesh, ``dt`` (or adaptive steps),
        events and ``save_at``; ``t_end`` may be later than the one it was written for
        (the run is then extended).  The output series is continued in place.
    dt0, dt_max : float, optional
        First and largest adaptive step (defaults ``1e-6 t_end`` and ``t_end / 20``).

    Returns
    -------
    RunResult
        The model's result (see ``model.make_result``).

    Raises
    ------
    InputError
        For bad times, events or checkpoints, before any step.
    ConvergenceError
        When a step fails and cannot be retried (the message names the step, the time
        and the residual reached).
    """
    events = list(events or [])
    configs = event_configurations(
        model.initial_configuration, events, model.space, model.check_configuration
    )
    if dt is None and not model.adaptive:
        raise InputError(f"{type(model).__name__} needs a step: pass dt")
    schedule = Schedule.build(t_end, dt, events, save_at)
    every = _positive_int(checkpoint_every, "checkpoint_every")
    if resume is not None and not Path(resume).is_file():  # before any folder is made
        raise InputError(f"checkpoint file not found: {resume}")
    prefix = None
    if output:
        prefix = Path(output).with_suffix("") if str(output).endswith(".pvd") else Path(output)
        check_writable(prefix, "output folder", folder=True)
        check_writable(prefix.with_suffix(".pvd"), "output file")
    if checkpoint:
        check_writable(checkpoint, "checkpoint file")
    t_end = schedule.t_end
    dt_min = 1e-10 * t_end
    control: AdaptiveSteps | FixedSteps
    if dt is None:
        control = AdaptiveSteps(dt0 or 1e-6 * t_end, dt_max or t_end / 20.0, dt_min)
    else:
        control = FixedSteps(float(dt), dt_min)
    names: dict = {}
    for dom in [model.initial_configuration.domain] + [c.domain for _, c in configs]:
        names.update(dict.fromkeys(open_part_weights(dom)))
    parts = list(names)

    with contextlib.ExitStack() as stack:
        for target, what in ((prefix, "output"), (checkpoint, "checkpoint")):
            if target:  # one run per output: refused before any work
                lock = RunLock(target, what)
                lock.acquire()
                stack.callback(lock.release)
        stack.callback(model.configure, model.initial_configuration)
        model.configure(model.initial_configuration)
        model.begin_run()
        state = model.initial_state()
        history = History(parts)
        history.start(0.0, model.record(state))
        run = RunState(
            model=model,
            schedule=schedule,
            state=state,
            history=history,
            step=control.first(),
            fingerprint=fingerprint(model),
        )
        pending = list(configs)
        entries = None
        if resume is not None:
            (run.state, run.history, run.snapshots, steps, memory, entries) = _restore(
                resume, model, schedule, parts, state, run.fingerprint
            )
            run.step, run.step_cap = steps
            control.cap = run.step_cap
            run.step = min(run.step, control.first()) if dt is not None else run.step
            tol = 1e-9 * run.step
            while pending and pending[0][0].time < run.t - tol:  # passed: applied already
                model.configure(pending.pop(0)[1])
            model.restore_solver_memory(memory)
        run.memory = model.solver_memory()
        trackers: list[SeriesTracker | CheckpointTracker | CallbackTracker | ProgressTracker] = []
        stack.callback(_close, trackers)
        if output:
            run.series = SeriesTracker(output, model.space.mesh, entries)
            trackers.append(run.series)
        if checkpoint:
            trackers.append(CheckpointTracker(checkpoint, every))
        if callback is not None:
            trackers.append(CallbackTracker(callback))
        trackers.append(ProgressTracker(t_end, progress, desc=model.name))
        stops = stack.enter_context(StopRequests())
        tic = time.perf_counter()
        try:
            _notify(trackers, "start", run, checkpoint)
            _integrate(run, pending, control, trackers, stops, dt, checkpoint)
        except BaseException as exc:
            name = is_stop(exc)
            if name is None:
                raise
            note = run.try_save(checkpoint) if checkpoint else None
            raise Interrupted(
                name,
                run.t,
                run.history.accepted,
                run.saved[2] if run.saved else None,
                run.kept() + (f"; {note}" if note else ""),
            ) from None
    return model.make_result(
        **run.history.arrays(),
        state=run.state,
        snapshots=run.snapshots,
        seconds=time.perf_counter() - tic,
        output=run.series.pvd if run.series else None,
    )


def _close(trackers) -> None:
    for tr in trackers:
        tr.close()


def _notify(trackers, method: str, run: RunState, checkpoint, *args) -> None:
    """Call every tracker's ``method``; an output write that fails (a full disk) stops
    the run with an :class:`OutputError` saying what the files on disk hold, after a
    last attempt to checkpoint the state if the checkpoint was not what failed."""
    for tr in trackers:
        try:
            getattr(tr, method)(run, *args)
        except OutputError as exc:
            note = None
            if checkpoint and not isinstance(tr, CheckpointTracker):
                note = run.try_save(checkpoint)
            raise OutputError(
                f"{exc}; the run stopped at t = {run.t:.6g} after {run.history.accepted} "
                f"steps. Kept: {run.kept()}" + (f"; {note}" if note else "") + ". Free space "
                "(or mend the folder) and "
                + ("resume from the checkpoint" if run.saved else "start the run again"),
                exc.path,
                exc.reason,
            ) from exc


def _integrate(run: RunState, pending, control, trackers, stops, dt, checkpoint) -> None:
    """The time loop: steps (retried smaller when they fail), events, marks, trackers."""
    model, schedule = run.model, run.schedule
    dt_min = control.dt_min
    imark = schedule.index_after(run.t)
    weights = open_part_weights(model.domain)
    while imark < schedule.marks.size:
        stops.check()  # a stop request deferred while the last step was recorded
        t = run.t
        while pending and pending[0][0].time <= t + 1e-9 * run.step:
            model.configure(pending.pop(0)[1])
            weights = open_part_weights(model.domain)
        target = float(schedule.marks[imark])
        tau = min(run.step, target - t)
        if target - t - tau < 1e-3 * tau:  # do not leave a sliver before a mark
            tau = target - t
        t0 = time.perf_counter()
        try:
            with stops.interruptible():
                outcome = model.advance(run.state, t, tau, estimate=dt is None)
        except ConvergenceError as exc:
            note = run.try_save(checkpoint) if checkpoint else None
            raise ConvergenceError(
                f"step {run.history.accepted + 1} (t = {t:.6g} -> {t + tau:.6g}, "
                f"dt = {tau:.3g}): {exc}" + (f" ({note})" if note else ""),
                residual=exc.residual,
                iterations=exc.iterations,
            ) from exc
        seconds = time.perf_counter() - t0
        run.history.attempt(outcome)
        if not outcome.converged or (dt is None and outcome.error > 1.0):
            run.history.reject()
            run.step = control.rejected(tau, outcome.converged, outcome.error)
            run.step_cap = control.cap
            if run.step < dt_min:
                note = run.try_save(checkpoint) if checkpoint else None  # the last good state
                what = (
                    "the solver did not converge"
                    if not outcome.converged
                    else f"error estimate {outcome.error:.3g} > 1"
                )
                raise ConvergenceError(
                    f"step {run.history.accepted + 1} from t = {t:.6g} with dt = "
                    f"{tau:.3g} failed ({what}; residual {outcome.residual:.3e} after "
                    f"{outcome.iterations} iterations) and the next step would be below "
                    f"dt_min = {dt_min:.2g}" + (f" ({note})" if note else ""),
                    residual=outcome.residual,
                    iterations=outcome.iterations,
                )
            continue
        landed = tau == target - t
        t_new = target if landed else t + tau
        run.state = outcome.state
        run.history.accept(t_new, tau, outcome, weights, seconds, model.record(run.state))
        run.memory = model.solver_memory()
        if landed:
            if schedule.is_save_time(t_new):
                run.snapshots.append((t_new, *model.snapshot(run.state)))
            imark += 1
        run.step = control.accepted(run.step, tau, outcome.error, landed)
        run.step_cap = control.cap
        run.finished = imark == schedule.marks.size
        _notify(trackers, "after_step", run, checkpoint, outcome)


class EngineModel:
    """Base of the models that run through :func:`run_model`: it gives them ``run``."""

    def run_options(self) -> dict:
        """Keyword arguments of :func:`run_model` the model sets itself (e.g. the first
        and largest adaptive step)."""
        return {}

    def run(
        self,
        t_end: float,
        dt: float | None = None,
        output: str | None = None,
        *,
        progress: bool = False,
        callback: Callable | None = None,
        events: Sequence[Event] | None = None,
        save_at: Sequence[float] = (),
        checkpoint: str | None = None,
        checkpoint_every: int = 10,
        resume: str | None = None,
    ) -> RunResult:
        """Integrate from the initial state (``h = h0``) to ``t_end``.

        Parameters
        ----------
        t_end : float
            Final time.
        dt : float, optional
            Fixed step, shortened to land on ``t_end``, event and ``save_at`` times.
            Models with a local error estimate (the BCRE model) take adaptive steps
            without it; the variational model needs it.
        output : str, optional
            Prefix of the VTK series: ``"out/run"`` writes ``out/run.pvd``, one VTU per
            step (``t = 0`` included) in ``out/run/`` and the history ``out/run.csv``
            (time, volume, inflow, outflow, outflow per open boundary part, balance
            error).  Every file is written atomically.
        progress : bool
            Show a progress bar (time, step, iterations, mass-balance error).
        callback : callable, optional
            Called after every step as ``callback(t, h, flux, m)`` (variational model)
            or ``callback(t, h, m)`` (BCRE model).
        events : list of Event, optional
            Changes of ``k``, of the open / wall parts or of the source during the run.
        save_at : sequence of float
            Times the steps land on exactly; the states there go to
            ``result.snapshots`` as ``(t, h)`` (variational) or ``(t, h, m)`` (BCRE).
        checkpoint : str, optional
            File (``.npz``) that receives the full state every ``checkpoint_every``
            steps, at the end, on interruption (Ctrl-C) and before a solver error is
            raised.
        resume : str, optional
            Checkpoint to continue from (same model, mesh, ``dt``, events and
            ``save_at``); a later ``t_end`` extends the run.  The output series is
            continued in place, and the resumed run repeats the uninterrupted one to
            round-off.

        Returns
        -------
        RunResult
            The model's result (:class:`~femsand.VariationalResult`,
            :class:`~femsand.BCREResult`).

        Raises
        ------
        InputError
            For bad times, events or checkpoint files, before any step.
        ConvergenceError
            When a step fails and cannot be retried with a smaller one; the message
            names the step, the time and the residual reached.
        """
        # the subclasses (the models) provide what ModelProtocol asks for
        return run_model(
            cast(ModelProtocol, self),
            t_end,
            dt,
            output=output,
            progress=progress,
            callback=callback,
            events=events,
            save_at=save_at,
            checkpoint=checkpoint,
            checkpoint_every=checkpoint_every,
            resume=resume,
            **self.run_options(),
        )
