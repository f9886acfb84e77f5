"""Sweeps on dask.distributed: a LocalCluster of worker processes on this machine, or
any running Dask scheduler.

The driver (the process that calls :func:`sweep`) checks the sweep, writes
``DIR/sweep.json`` (what the sweep is), submits one task per run and rewrites
``DIR/sweep.csv`` atomically after every run that finishes or fails.  The workers
write each run's folder ``DIR/run_NNN/``; on another machine they need the mesh files
and ``DIR`` at the same paths (a shared file system).
"""

from __future__ import annotations

import json
import os
import warnings
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path

from femsand.io.case import Case
from femsand.io.files import check_writable
from femsand.run.sweep import SweepError, SweepPlan, _json, plan_sweep
from femsand.run.sweep_table import SweepTable
from femsand.run.sweep_task import RunTask, execute, read_row, write_json

__all__ = ["sweep", "local_cluster"]


def local_cluster(workers: int | None = None):
    """A LocalCluster of ``workers`` single-threaded worker processes (default: the
    number of cores) and a client of it; the workers import the driver's femsand."""
    import sys

    from distributed import Client, LocalCluster

    n = workers or os.cpu_count() or 1
    cluster = LocalCluster(
        n_workers=n, threads_per_worker=1, processes=True, dashboard_address=None
    )
    client = Client(cluster)
    import femsand

    paths = [str(Path(femsand.__file__).resolve().parents[1])]
    paths += [str(Path(p).resolve()) for p in sys.path if p and Path(p).is_dir()]
    client.register_plugin(_sys_path_plugin(list(dict.fromkeys(paths))))
    return cluster, client


def _sys_path_plugin(paths):
    """A worker plugin that puts the driver's import path first, so that the workers of
    a LocalCluster import the same femsand (and the modules of sweep functions) as the
    driver, whichever femsand is installed."""
    from distributed.diagnostics.plugin import WorkerPlugin

    class SysPath(WorkerPlugin):
        name = "femsand-sys-path"

        def setup(self, worker):
            import sys

            for p in reversed(paths):
                if p in sys.path:
                    sys.path.remove(p)
                sys.path.insert(0, p)

    return SysPath()


def _check_workers(client) -> None:
    """Every worker must import this femsand's sweep runner (a worker with an older
    femsand could not even receive the tasks)."""

    def probe():
        try:
            import femsand.run.sweep_task  # noqa: F401

            return None
        except Exception as exc:
            return f"{type(exc).__name__}: {exc}"

    bad = {w: why for w, why in client.run(probe).items() if why}
    if bad:
        w, why = next(iter(bad.items()))
        raise SweepError(
            f"{len(bad)} worker(s) cannot run femsand sweeps, e.g. {w}: {why} "
            "(install this version of femsand on every worker)"
        )


def _check_folder(out: Path, plan: SweepPlan, resume: bool) -> None:
    check_writable(out, "sweep output folder", folder=True)
    manifest = out / "sweep.json"
    mine = json.loads(_json(plan.manifest()))
    if resume and manifest.is_file():
        try:
            theirs = json.loads(manifest.read_text())
        except ValueError:
            theirs = None
        if theirs != mine:
            raise SweepError(
                f"{out} holds another sweep (its sweep.json differs: case, key paths, "
                "values or zip); resume it with the same ones, or choose another folder"
            )
    write_json(manifest, mine)


def _validate_workers(workers) -> None:
    if workers is not None and (
        isinstance(workers, bool) or int(workers) != workers or workers < 1
    ):
        raise SweepError(f"workers must be a positive integer, got {workers!r}")


def sweep(
    case: str | os.PathLike | Case | Callable,
    vary: Mapping | Sequence[str] | None = None,
    *,
    zip: bool | None = None,
    workers: int | None = None,
    client=None,
    output: str | os.PathLike | None = None,
    resume: bool = False,
    progress: bool = False,
    checkpoint_every: int = 10,
) -> SweepTable:
    """Run a parameter sweep on a Dask cluster and collect one row per run.

    Parameters
    ----------
    case : path, Case or callable
        A case file (TOML; its ``[sweep]`` table is used and ``vary`` adds to it), or a
        function ``case(**params) -> (model, run_kwargs)`` whose keyword arguments
        are varied (``run_kwargs``: ``t_end``, ``dt``, ``events``, ... of ``run``).
    vary : dict or sequence of str
        ``{key path: [values]}`` (``{"model.k": [0.6, 0.8], "sources.0.rate": [1, 2]}``)
        or ``KEY=V1,V2`` specs as on the command line.
    zip : bool, optional
        Pair the value lists (equal lengths) instead of running every combination.
    workers : int, optional
        Worker processes of the LocalCluster started for the sweep (default: the
        number of cores).  Ignored with ``client``.
    client : distributed.Client, optional
        A client of a running cluster (``Client("tcp://host:8786")``).
    output : path, optional
        The sweep's folder (default ``[output].folder/NAME_sweep`` for a case file,
        ``sweep`` for a function): ``sweep.csv``, ``sweep.json`` and ``run_NNN/``.
    resume : bool
        Keep the runs of an earlier call that finished (read back from their
        ``result.json``), continue the interrupted ones from their checkpoints and run
        the rest; failed runs are run again.
    progress : bool
        Show a progress bar counting the runs done.
    checkpoint_every : int
        Steps between checkpoints of every run.

    Returns
    -------
    SweepTable
        One row per run, in the sweep's order (see :class:`SweepTable`).

    Raises
    ------
    SweepError
        For a bad key path or value (naming them), unequal lists under ``zip``, or an
        output folder holding another sweep, before any run starts.

    Warns
    -----
    UserWarning
        When runs failed (their rows hold the error; the others ran to the end).

    Examples
    --------
    Two angles of repose on a small bin, on an in-process cluster (``workers=N``
    starts a LocalCluster of N processes instead):

    >>> import tempfile
    >>> import femsand as fs
    >>> from distributed import Client
    >>> def case(k):
    ...     dom = fs.Domain.rectangle((0, 0), (1, 1), h=0.25, open="bottom")
    ...     model = fs.VariationalModel(dom, k=k, source=fs.DiskSource((0.5, 0.5), 0.2, 1.0))
    ...     return model, {"t_end": 0.2, "dt": 0.1}
    >>> client = Client(processes=False, n_workers=1, threads_per_worker=1,
    ...                 dashboard_address=None)
    >>> tab = fs.sweep(case, {"k": [0.5, 1.0]}, client=client, output=tempfile.mkdtemp())
    >>> client.close()
    >>> [r["status"] for r in tab.rows]
    ['done', 'done']
    >>> [round(float(v), 12) for v in tab.column("inflow")]
    [0.2, 0.2]
    """
    _validate_workers(workers)
    if (
        isinstance(checkpoint_every, bool)
        or int(checkpoint_every) != checkpoint_every
        or (checkpoint_every < 1)
    ):
        raise SweepError(f"checkpoint_every must be a positive integer, got {checkpoint_every!r}")
    plan = plan_sweep(case, vary, zip=zip)
    if output is None:
        if isinstance(plan.case, Case):
            output = Path(plan.case.output.get("folder", "out")) / f"{plan.name}_sweep"
        else:
            output = Path("sweep")
    out = Path(output).resolve()
    _check_folder(out, plan, resume)

    payload = None
    if not isinstance(plan.case, Case):
        import cloudpickle

        payload = cloudpickle.dumps(plan.case)
    rows: list = []
    tasks: list = []
    for run in plan.runs:
        folder = out / run.folder
        old = read_row(folder) if resume else None
        if old is not None and old.get("status") == "done":
            rows.append(old)
            continue
        if folder.is_dir():  # a result left by an earlier sweep is no longer valid
            (folder / "result.json").unlink(missing_ok=True)
        rows.append({"run": run.index, **run.params, "status": "pending", "folder": str(folder)})
        tasks.append(
            RunTask(
                index=run.index,
                params=run.params,
                folder=str(folder),
                name=plan.name,
                raw=run.raw,
                case_path=str(plan.case.path.resolve()) if run.raw is not None else None,
                build=None if run.raw is not None else payload,
                resume=resume,
                checkpoint_every=int(checkpoint_every),
            )
        )
    table = SweepTable(plan.keys, rows, executed=[t.index for t in tasks])
    table.to_csv(out / "sweep.csv")
    if tasks:
        _run_tasks(tasks, table, out, workers, client, progress)
    if table.failed:
        first = table.failed[0]
        warnings.warn(
            f"{len(table.failed)} of {len(table)} sweep runs failed (see {out / 'sweep.csv'}); "
            f"run {first['run']}: {first.get('error', '')}",
            stacklevel=2,
        )
    return table


def _run_tasks(tasks, table: SweepTable, out: Path, workers, client, progress) -> None:
    from distributed import as_completed
    from tqdm.auto import tqdm

    cluster = None
    if client is None:
        cluster, client = local_cluster(workers)
    bar = tqdm(
        total=len(table),
        initial=len(table) - len(tasks),
        desc="sweep",
        unit="run",
        disable=not progress,
    )
    futures = {}
    try:
        _check_workers(client)
        for t in tasks:
            futures[
                client.submit(
                    execute, t, pure=False, key=f"femsand-run-{t.index}-{os.getpid()}-{id(t)}"
                )
            ] = t
        for fut in as_completed(list(futures)):
            t = futures[fut]
            try:
                row = fut.result()
            except Exception as exc:  # the worker died, or the task could not be sent
                row = {
                    "run": t.index,
                    **t.params,
                    "status": "failed",
                    "error": f"{type(exc).__name__}: {exc}",
                    "folder": t.folder,
                }
                if Path(t.folder).is_dir():
                    write_json(Path(t.folder) / "result.json", row)
            table.rows[t.index] = row
            table.to_csv(out / "sweep.csv")
            bar.update(1)
            if row.get("status") == "failed":
                bar.write(f"run {t.index} failed: {row.get('error', '')}")
    finally:
        bar.close()
        for fut in futures:
            if not fut.done():
                fut.cancel()
        if cluster is not None:
            client.close()
            cluster.close()
