"""One run of a sweep, as a worker executes it: build the model, run it into the run's
folder with a checkpoint, and return its row of the sweep table.

A run's folder holds its VTK series (``NAME.pvd``, ``NAME/step_*.vtu``), its history
``NAME.csv``, its checkpoint ``NAME.checkpoint.npz``, ``params.json`` and, once the run
has finished or failed, ``result.json`` (its row), all written atomically.
"""

from __future__ import annotations

import json
import os
import time
import traceback
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from femsand.io.files import atomic_write_text

__all__ = ["RunTask", "execute", "result_row", "read_row", "write_json"]


@dataclass
class RunTask:
    """Everything a worker needs for one run (sent to it by the scheduler).

    Attributes
    ----------
    index : int
    params : dict
        Key path -> value.
    folder : str
        The run's folder.
    name : str
        Name of its VTK series.
    raw : dict or None
        The case file with the values put in; ``case_path`` resolves its relative paths.
    case_path : str or None
    build : bytes or callable or None
        ``build(**params) -> (model, run_kwargs)`` when the sweep varies a function,
        pickled (cloudpickle) by the driver and unpickled by :func:`execute`, so that a
        worker that cannot import the function's module records a failed run instead
        of failing to receive the task.
    resume : bool
        Continue from the run's checkpoint when it has one.
    checkpoint_every : int
    """

    index: int
    params: dict
    folder: str
    name: str
    raw: dict | None = None
    case_path: str | None = None
    build: Any = None
    resume: bool = False
    checkpoint_every: int = 10


def write_json(path: Path, data) -> None:
    """Write ``data`` as JSON, atomically."""
    from femsand.run.sweep import _json

    atomic_write_text(path, json.dumps(json.loads(_json(data)), indent=1), durable=True)


def read_row(folder: str | Path) -> dict | None:
    """The row a finished or failed run left in its folder, if any."""
    path = Path(folder) / "result.json"
    if not path.is_file():
        return None
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return None


def result_row(res) -> dict:
    """The metrics of a :class:`~femsand.RunResult` as a row of the sweep table."""
    row = {
        "t_end": float(res.times[-1]),
        "volume": float(res.volume[-1]),
        "inflow": float(res.inflow[-1]),
        "outflow": float(res.outflow[-1]),
        "balance_error": float(np.abs(res.balance_error[-1])),
        "max_height": float(np.max(res.h)),
        "max_thickness": float(np.max(res.h - res.h0)),
        "max_slope_ratio": float(np.max(res.max_slope_ratio)),
        "steps": int(res.accepted),
        "rejected": int(res.rejected),
        "iterations": int(res.total_iterations),
    }
    for part, v in res.outflow_by_part.items():
        row[f"outflow:{part}"] = float(v[-1])
    return row


def _worker_name() -> str:
    try:
        from distributed import get_worker

        return get_worker().address
    except (ImportError, ValueError):
        return f"pid {os.getpid()}"


def _build(task: RunTask):
    output: str | None
    if task.build is not None:
        build = task.build
        if isinstance(build, bytes):
            import cloudpickle

            try:
                build = cloudpickle.loads(build)
            except ImportError as exc:
                raise ImportError(
                    f"this worker cannot import the sweep function: {exc} (a function of "
                    "a module must be importable on every worker, e.g. on its sys.path)"
                ) from exc
        out = build(**task.params)
        if not (isinstance(out, tuple) and len(out) == 2 and isinstance(out[1], dict)):
            from femsand.errors import InputError

            raise InputError(
                "a sweep function must return (model, run_kwargs), e.g. "
                "(VariationalModel(...), {'t_end': 1.0, 'dt': 0.1})"
            )
        model, kw = out
        kw = dict(kw)
        prefix = str(Path(task.folder) / task.name)
        output = prefix
    else:
        from femsand.io.case import validate

        # a task without a function is a case file's (see femsand.run.cluster)
        assert task.raw is not None and task.case_path is not None
        case = validate(task.raw, Path(task.case_path))
        model = case.make_model(case.domain())
        prefix = str(Path(task.folder) / task.name)
        output = prefix if case.output.get("vtk", True) else None
        kw = case.run_kwargs(output)
    for k in ("output", "checkpoint", "resume", "progress", "checkpoint_every"):
        kw.pop(k, None)
    return model, kw, output, prefix


def execute(task: RunTask) -> dict:
    """Run one sweep run with one BLAS thread; never raises for a failing run.

    Returns
    -------
    dict
        The run's row: its parameters, ``status`` (``done`` or ``failed``), the metrics
        of :func:`result_row` or ``error``, ``seconds``, ``resumed_from``, ``worker``
        and ``folder``.  The same row is written to ``result.json`` in its folder.
    """
    from threadpoolctl import threadpool_limits

    folder = Path(task.folder)
    folder.mkdir(parents=True, exist_ok=True)
    write_json(folder / "params.json", task.params)
    row: dict = {"run": task.index, **task.params}
    tic = time.perf_counter()
    try:
        with threadpool_limits(limits=1):
            model, kw, output, prefix = _build(task)
            ck = prefix + ".checkpoint.npz"
            resumed_from = 0.0
            if task.resume and Path(ck).is_file():
                from femsand.io.checkpoint import load_checkpoint

                resumed_from = float(load_checkpoint(ck)["t"])
                kw["resume"] = ck
            res = model.run(
                output=output, checkpoint=ck, checkpoint_every=task.checkpoint_every, **kw
            )
            if output and task.raw is not None and task.raw.get("output", {}).get("png"):
                from femsand.viz import plot_surface

                plot_surface(res, prefix + ".png")
        row.update(status="done", **result_row(res), resumed_from=resumed_from)
    except Exception as exc:  # recorded in the table; the sweep goes on
        last = traceback.extract_tb(exc.__traceback__)[-1:]
        where = f" ({Path(last[0].filename).name}:{last[0].lineno})" if last else ""
        row.update(status="failed", error=f"{type(exc).__name__}: {exc}{where}")
    row.update(seconds=time.perf_counter() - tic, worker=_worker_name(), folder=str(folder))
    write_json(folder / "result.json", row)
    return row
