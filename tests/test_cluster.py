"""Sweeps on a 2-worker LocalCluster: the same answers as the runs done one by one,
resume without redoing finished runs, failed runs recorded while the others finish."""

import copy
import csv
import json
import subprocess
import sys
import textwrap

import numpy as np
import pytest
from threadpoolctl import threadpool_limits

import femsand as fs
from femsand.cli import main
from femsand.io.case import load_case, validate
from femsand.io.checkpoint import load_checkpoint
from femsand.run.cluster import local_cluster
from femsand.run.sweep import plan_sweep
from femsand.run.sweep_task import RunTask, execute

pytestmark = pytest.mark.slow

METRICS = ["volume", "inflow", "outflow", "outflow:open", "max_height", "max_slope_ratio"]


@pytest.fixture(scope="module")
def client():
    cluster, client = local_cluster(2)
    yield client
    client.close()
    cluster.close()


def _one_by_one(case, params):
    """The run of ``params`` done directly in this process."""
    c = load_case(case)
    raw = copy.deepcopy(c.raw)
    for key, v in params.items():
        table, *rest = key.split(".")
        node = raw[table]
        for p in rest[:-1]:
            node = node[int(p)] if isinstance(node, list) else node[p]
        node[rest[-1]] = v
    c = validate(raw, c.path)
    with threadpool_limits(limits=1):
        return c.make_model(c.domain()).run(**c.run_kwargs(None))


def _close(a, b):
    return abs(a - b) <= 1e-12 * max(1.0, abs(b))


def test_sweep_on_two_workers_equals_the_runs_one_by_one(case, tmp_path, client):
    vary = {"model.k": [0.6, 0.9], "sources.0.rate": [0.5, 1.0]}
    tab = fs.sweep(case, vary, client=client, output=tmp_path / "s")
    assert len(tab) == 4 and len(tab.done) == 4 and tab.executed == [0, 1, 2, 3]
    assert len({r["worker"] for r in tab.rows}) == 2  # both workers ran runs
    for row in tab.rows:
        res = _one_by_one(case, {k: row[k] for k in vary})
        assert row["steps"] == len(res.times) - 1 == 4
        assert row["iterations"] == res.total_iterations
        for m, v in (
            ("volume", res.volume[-1]),
            ("inflow", res.inflow[-1]),
            ("outflow", res.outflow[-1]),
            ("outflow:open", res.outflow_by_part["open"][-1]),
            ("max_height", res.h.max()),
            ("max_slope_ratio", res.max_slope_ratio.max()),
        ):
            assert _close(row[m], v), (m, row[m], v)
        # the whole final surface, from the run's checkpoint
        ck = load_checkpoint(tmp_path / "s" / f"run_{row['run']:03d}" / "bin.checkpoint.npz")
        assert np.abs(ck["state:h"] - res.h).max() <= 1e-12
        # the source rate really reached the run: inflow = rate * t_end
        assert row["inflow"] == pytest.approx(row["sources.0.rate"] * 1.0, rel=1e-12)
    # sweep.csv holds the same numbers to full precision
    with open(tmp_path / "s" / "sweep.csv") as f:
        back = list(csv.DictReader(f))
    assert [float(r["outflow"]) for r in back] == [r["outflow"] for r in tab.rows]
    assert {r["status"] for r in back} == {"done"}
    folder = tmp_path / "s" / "run_002"
    assert json.loads((folder / "params.json").read_text()) == {
        "model.k": 0.9,
        "sources.0.rate": 0.5,
    }
    assert (folder / "bin.pvd").is_file() and len(list((folder / "bin").glob("*.vtu"))) == 5
    assert not list((tmp_path / "s").rglob("*.tmp"))  # every file renamed into place


def test_a_killed_sweep_resumes_without_redoing_finished_runs(case, tmp_path, client):
    vary = {"model.k": [0.6, 0.7, 0.8, 0.9]}
    out = tmp_path / "s"
    full = fs.sweep(case, vary, client=client, output=out, checkpoint_every=1)
    # the state a kill leaves: runs 0 and 1 finished; run 2 cut at t = 0.5 (its
    # checkpoint and series up to there); run 3 cut after its last checkpoint
    plan = plan_sweep(case, vary)
    run = plan.runs[2]
    raw = copy.deepcopy(run.raw)
    raw["time"]["t_end"] = 0.5
    (out / "run_002" / "bin").rename(out / "old_series")  # written again up to t = 0.5
    execute(RunTask(2, run.params, str(out / "run_002"), "bin", raw, str(case), checkpoint_every=1))
    for i in (2, 3):
        (out / f"run_{i:03d}" / "result.json").unlink()
    before = [(out / f"run_{i:03d}" / "result.json").stat().st_mtime_ns for i in (0, 1)]

    resumed = fs.sweep(case, vary, client=client, output=out, resume=True, checkpoint_every=1)
    assert resumed.executed == [2, 3]
    assert [r["resumed_from"] for r in resumed.rows[2:]] == [0.5, 1.0]
    after = [(out / f"run_{i:03d}" / "result.json").stat().st_mtime_ns for i in (0, 1)]
    assert after == before and resumed.rows[:2] == [
        json.loads(json.dumps(r)) for r in full.rows[:2]
    ]
    for a, b in zip(resumed.rows, full.rows):
        assert a["status"] == "done" and a["steps"] == b["steps"] == 4
        for m in METRICS:
            assert _close(a[m], b[m]), (a["run"], m)
    # the interrupted run continued its series: one frame per time level
    assert len(list((out / "run_002" / "bin").glob("*.vtu"))) == 5
    # a resume with other values is refused before anything runs
    with pytest.raises(fs.SweepError, match="holds another sweep"):
        fs.sweep(case, {"model.k": [0.6, 0.7]}, client=client, output=out, resume=True)


KILL_CASE = """
import os, signal
import femsand as fs

def build(k):
    dom = fs.Domain.disk(1.0, h=0.2)
    model = fs.VariationalModel(dom, k=k, source=fs.PointSource((0.0, 0.0), 1.0))

    def kill(t, *args):  # the whole sweep dies half-way through the run k = 0.8
        if k == 0.8 and t > 0.45 and os.environ.get("FEMSAND_KILL_SWEEP"):
            os.kill(os.getppid(), signal.SIGKILL)  # the driver, which started this worker
            os._exit(1)

    return model, {"t_end": 1.0, "dt": 0.125, "callback": kill}
"""


def test_a_sweep_killed_mid_run_resumes_from_checkpoints(tmp_path, client):
    (tmp_path / "killcase.py").write_text(KILL_CASE)
    out = tmp_path / "s"
    ks = [0.6, 0.7, 0.8, 0.9]
    script = textwrap.dedent(f"""
        import sys
        sys.path.insert(0, {str(tmp_path)!r})
        import femsand as fs, killcase
        if __name__ == "__main__":
            fs.sweep(killcase.build, {{"k": {ks!r}}}, workers=1, output={str(out)!r},
                     checkpoint_every=1)
    """)
    env = {**__import__("os").environ, "FEMSAND_KILL_SWEEP": "1"}
    proc = subprocess.run(
        [sys.executable, "-c", script], capture_output=True, text=True, timeout=300, env=env
    )
    assert proc.returncode == -9, proc.stderr
    # runs 0 and 1 finished, run 2 was cut at t = 0.5 after its checkpoint, run 3 never ran
    assert [(out / f"run_{i:03d}" / "result.json").is_file() for i in range(4)] == [
        True,
        True,
        False,
        False,
    ]
    assert float(load_checkpoint(out / "run_002" / "run.checkpoint.npz")["t"]) == 0.5
    with open(out / "sweep.csv") as f:
        assert [r["status"] for r in csv.DictReader(f)] == ["done", "done", "pending", "pending"]

    sys.path.insert(0, str(tmp_path))
    try:
        import killcase

        # workers that cannot import the function's module: a failed run, not a hang
        with pytest.warns(UserWarning, match="1 of 1 sweep runs failed"):
            tab = fs.sweep(killcase.build, {"k": [0.6]}, client=client, output=tmp_path / "x")
        assert (
            "cannot import the sweep function: No module named 'killcase'" in (tab.rows[0]["error"])
        )
        client.run(lambda p: sys.path.insert(0, p), str(tmp_path))  # now they can
        tab = fs.sweep(killcase.build, {"k": ks}, client=client, output=out, resume=True)
    finally:
        sys.path.remove(str(tmp_path))
        sys.modules.pop("killcase", None)
    assert tab.executed == [2, 3] and [r["status"] for r in tab.rows] == ["done"] * 4
    assert [r["resumed_from"] for r in tab.rows] == [0.0, 0.0, 0.5, 0.0]
    for row in tab.rows:
        model, kw = killcase.build(row["k"])
        with threadpool_limits(limits=1):
            res = model.run(t_end=kw["t_end"], dt=kw["dt"])
        assert row["steps"] == 8
        for m, v in (("volume", res.volume[-1]), ("max_height", res.h.max())):
            assert _close(row[m], v), (row["run"], m)
        ck = load_checkpoint(out / row["folder"].rsplit("/", 1)[-1] / "run.checkpoint.npz")
        assert np.abs(ck["state:h"] - res.h).max() <= 1e-12


def test_a_failing_run_is_recorded_and_the_rest_complete(case, tmp_path, client, capsys):
    # the group "spout" is not in the mesh: known only when a worker reads the mesh
    vary = {"mesh.open": ["open", "spout"], "model.k": [0.6, 0.9]}
    with pytest.warns(UserWarning, match="2 of 4 sweep runs failed"):
        tab = fs.sweep(case, vary, client=client, output=tmp_path / "s")
    assert [r["status"] for r in tab.rows] == ["done", "done", "failed", "failed"]
    for r in tab.failed:
        assert r["error"].startswith("BoundaryError") and "spout" in r["error"]
    for r in tab.done:
        res = _one_by_one(case, {"model.k": r["model.k"]})
        assert _close(r["outflow"], res.outflow[-1])
    with open(tmp_path / "s" / "sweep.csv") as f:
        back = list(csv.DictReader(f))
    assert [r["status"] for r in back] == ["done", "done", "failed", "failed"]
    assert "spout" in back[3]["error"] and back[0]["error"] == ""

    # a function case: a bad argument fails in the worker when the model is built
    def build(k):
        dom = fs.Domain.disk(1.0, h=0.25)
        model = fs.VariationalModel(dom, k=k, source=fs.PointSource((0.0, 0.0), 1.0))
        return model, {"t_end": 0.2, "dt": 0.1}

    with pytest.warns(UserWarning, match="1 of 3 sweep runs failed"):
        tab = fs.sweep(build, {"k": [1.0, -1.0, 0.5]}, client=client, output=tmp_path / "f")
    assert [r["status"] for r in tab.rows] == ["done", "failed", "done"]
    assert "InputError" in tab.rows[1]["error"] and "k" in tab.rows[1]["error"]
    # a point source on an open disk: the volume is what it delivered, the cone
    # (h = H - k r) is higher for a steeper slope
    for r in tab.done:
        assert r["volume"] == pytest.approx(0.2, rel=1e-9)
    assert tab.rows[0]["max_height"] > tab.rows[2]["max_height"]
    assert (tmp_path / "f" / "run_000" / "run.pvd").is_file()


def test_cli_sweep_on_a_scheduler(case, tmp_path, client, capsys):
    case.write_text(case.read_text() + "[sweep]\nmodel.k = [0.7, 0.9]\n")
    addr = client.scheduler.address
    out = tmp_path / "s"
    argv = ["sweep", str(case), "--vary", "time.dt=0.25,0.5", "--scheduler", addr]
    assert main(argv + ["--out", str(out), "--quiet"]) == 0
    text = capsys.readouterr().out
    assert "4 runs over model.k, time.dt (product)" in text and "4 of 4 runs done" in text
    assert main(argv + ["--out", str(out), "--quiet", "--resume"]) == 0
    assert "(4 finished earlier)" in capsys.readouterr().out
    assert (
        main(
            [
                "sweep",
                str(case),
                "--vary",
                "mesh.open=spout",
                "--scheduler",
                addr,
                "--out",
                str(tmp_path / "f"),
                "--quiet",
            ]
        )
        == 1
    )
    assert "run 0 failed: BoundaryError" in capsys.readouterr().out


def test_workers_without_this_femsand_are_refused(case, tmp_path, client):
    # a worker on which femsand's sweep runner cannot be imported (an older femsand)
    client.run(lambda: sys.modules.__setitem__("femsand.run.sweep_task", None))
    try:
        with pytest.raises(fs.SweepError, match="2 worker.s. cannot run femsand sweeps"):
            fs.sweep(case, {"model.k": [0.7]}, client=client, output=tmp_path / "s")
    finally:
        client.run(lambda: sys.modules.pop("femsand.run.sweep_task", None))
    assert fs.sweep(case, {"model.k": [0.7]}, client=client, output=tmp_path / "s").done
