"""Checkpoints: interrupted runs resume to the same answer; solver errors name the step."""

import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

import femsand as fs
from femsand.io.vtk import read_pvd

SETUP = """
import femsand as fs
dom = fs.Domain.rectangle((0, 0), (1, 1), h=0.1, open="bottom")
model = fs.VariationalModel(dom, k=1.0, source=fs.DiskSource((0.5, 0.6), 0.15, 1.0),
                            solver="{solver}")
kw = dict(t_end=1.0, dt=0.1, events=[fs.Event(0.55, k=0.8)])
"""


def _model(solver="ipm"):
    ns = {}
    exec(SETUP.format(solver=solver), ns)
    return ns["model"], ns["kw"]


def _interrupted_and_resumed(model, kw, t_stop, every, tmp_path, name):
    """(uninterrupted run, run stopped by Ctrl-C after t_stop and resumed, its PVD entries)."""
    ref = model.run(**kw)

    def stop(t, *a):
        if t > t_stop:
            raise KeyboardInterrupt

    ck, out = str(tmp_path / f"{name}.npz"), str(tmp_path / name)
    with pytest.raises(KeyboardInterrupt):
        model.run(**kw, checkpoint=ck, checkpoint_every=every, callback=stop, output=out)
    res = model.run(**kw, checkpoint=ck, resume=ck, output=out)
    return ref, res, read_pvd(tmp_path / f"{name}.pvd")


@pytest.mark.parametrize("solver", ["ipm", "alg2"])
def test_interrupt_and_resume_matches_uninterrupted_run(tmp_path, solver):
    model, kw = _model(solver)
    ref, res, entries = _interrupted_and_resumed(model, kw, 0.45, 3, tmp_path, "run")
    np.testing.assert_allclose(res.h, ref.h, rtol=0, atol=1e-12)
    np.testing.assert_allclose(res.flux, ref.flux, rtol=0, atol=1e-12)
    np.testing.assert_allclose(res.volume, ref.volume, rtol=0, atol=1e-12)
    np.testing.assert_allclose(res.outflow, ref.outflow, rtol=0, atol=1e-12)
    np.testing.assert_allclose([t for t, _ in entries], ref.times)
    assert len({str(p) for _, p in entries}) == len(entries)


def test_killed_process_resumes(tmp_path):
    script = SETUP.format(solver="ipm") + textwrap.dedent(f"""
        import os, signal
        def die(t, *a):
            if t > 0.65:
                os.kill(os.getpid(), signal.SIGKILL)
        model.run(**kw, checkpoint={str(tmp_path / "ck.npz")!r}, checkpoint_every=1,
                  output={str(tmp_path / "run")!r}, callback=die)
    """)
    proc = subprocess.run(
        [sys.executable, "-c", script], capture_output=True, text=True, timeout=300
    )
    assert proc.returncode == -9, proc.stderr
    model, kw = _model("ipm")
    part = read_pvd(tmp_path / "run.pvd")
    assert 0.65 < part[-1][0] < 1.0  # killed mid-run, the series is readable
    ck = str(tmp_path / "ck.npz")
    with pytest.warns(RuntimeWarning, match="taking over the stale lock") as stale:
        res = model.run(**kw, resume=ck, checkpoint=ck, output=str(tmp_path / "run"))
    assert sorted(Path(str(w.message).split()[5]).name for w in stale) == [
        "ck.npz.lock",
        "run.lock",
    ]
    ref = model.run(**kw)
    np.testing.assert_allclose(res.h, ref.h, rtol=0, atol=1e-12)
    entries = read_pvd(tmp_path / "run.pvd")
    np.testing.assert_allclose([t for t, _ in entries], ref.times)
    assert all(p.is_file() for _, p in entries)
    assert not list(tmp_path.rglob("*.tmp")) and not list(tmp_path.glob("*.lock"))


def test_resume_with_other_parameters_is_refused(tmp_path):
    model, kw = _model()
    ck = tmp_path / "c.npz"
    model.run(**kw, checkpoint=str(ck))
    with pytest.raises(
        fs.InputError, match="other times: it was run with dt = 0.1 steps, not dt = 0.05"
    ):
        model.run(t_end=1.0, dt=0.05, events=kw["events"], resume=str(ck))
    with pytest.raises(fs.InputError, match="no step of it ended at t = 0.35"):
        model.run(**kw, save_at=[0.35], resume=str(ck))
    with pytest.raises(fs.InputError, match="beyond t_end"):
        model.run(t_end=0.5, dt=0.1, events=kw["events"], resume=str(ck))
    with pytest.raises(fs.InputError, match="not found"):
        model.run(**kw, resume=str(tmp_path / "none.npz"))
    other = fs.VariationalModel(fs.Domain.rectangle((0, 0), (1, 1), h=0.2, open="bottom"))
    with pytest.raises(fs.InputError, match="another mesh"):
        other.run(**kw, resume=str(ck))
    bcre = fs.BCREModel(model.domain, nu=0.1, lam=0.01)
    with pytest.raises(fs.InputError, match="written by VariationalModel, not BCREModel"):
        bcre.run(t_end=1.0, dt=0.1, resume=str(ck))


def _counting(model):
    """Count the steps the model computes."""
    calls = []
    advance = model.advance

    def counted(*a, **k):
        calls.append(a[1])
        return advance(*a, **k)

    model.advance = counted
    return calls


@pytest.mark.parametrize("kind", ["variational", "bcre"])
def test_finished_run_extends_to_a_later_t_end(tmp_path, kind):
    dom = fs.Domain.rectangle((0, 0), (1, 1), h=0.1, open="bottom")
    src = fs.DiskSource((0.5, 0.6), 0.15, 1.0)
    if kind == "variational":
        model = fs.VariationalModel(dom, k=1.0, source=src)
        kw = dict(dt=0.1, events=[fs.Event(0.55, k=0.8)])
    else:
        model = fs.BCREModel(dom, k=1.0, nu=0.2, lam=0.02, source=src)
        kw = dict(dt=0.02, events=[fs.Event(0.35, source=None)])
    ref = model.run(t_end=0.8, **kw)
    ck, out = str(tmp_path / "c.npz"), str(tmp_path / "run")
    first = model.run(t_end=0.4, **kw, checkpoint=ck, output=out)
    calls = _counting(model)
    ext = model.run(t_end=0.8, **kw, checkpoint=ck, resume=ck, output=out)
    # only the remaining steps were computed, and they continue the first run
    attempts = ref.accepted + ref.rejected - first.accepted - first.rejected
    assert len(calls) == attempts and calls[0] == pytest.approx(0.4)
    assert (ext.accepted, ext.rejected) == (ref.accepted, ref.rejected)
    np.testing.assert_allclose(ext.times, ref.times, rtol=0, atol=1e-14)
    np.testing.assert_allclose(ext.h, ref.h, rtol=0, atol=1e-12)
    for name in ("volume", "inflow", "outflow"):
        np.testing.assert_allclose(getattr(ext, name), getattr(ref, name), rtol=0, atol=1e-12)
    np.testing.assert_allclose([t for t, _ in read_pvd(tmp_path / "run.pvd")], ref.times)


def test_solver_failure_names_step_and_time_and_keeps_last_state(tmp_path):
    dom = fs.Domain.disk(1.0, h=0.15)
    model = fs.VariationalModel(
        dom,
        k=1.0,
        source=fs.PointSource((0, 0), 1.0),
        solver="alg2",
        solver_options=dict(max_iter=30),
    )
    ck = tmp_path / "c.npz"
    with pytest.raises(fs.ConvergenceError, match=r"step 1 \(t = 0 -> 0.1.*residual") as e:
        model.run(t_end=0.3, dt=0.1, checkpoint=str(ck))
    assert e.value.residual > 0
    assert ck.is_file()


@pytest.mark.parametrize("dt", [None, 0.02], ids=["adaptive", "fixed"])
def test_bcre_interrupt_and_resume_matches_uninterrupted_run(tmp_path, dt):
    dom = fs.Domain.rectangle((0, 0), (1, 1), h=0.1, wall=["left", "bottom"])
    model = fs.BCREModel(dom, k=1.0, nu=0.2, lam=0.02, source=fs.DiskSource((0.0, 0.0), 0.15, 0.5))
    kw = dict(t_end=0.3, dt=dt, save_at=[0.15])
    ref, res, entries = _interrupted_and_resumed(model, kw, 0.17, 4, tmp_path, "b")
    np.testing.assert_allclose(res.times, ref.times, rtol=0, atol=1e-14)
    np.testing.assert_allclose(res.h, ref.h, rtol=0, atol=1e-12)
    np.testing.assert_allclose(res.m, ref.m, rtol=0, atol=1e-12)
    np.testing.assert_allclose(res.volume, ref.volume, rtol=0, atol=1e-12)
    assert res.accepted == ref.accepted and res.rejected == ref.rejected
    assert len(res.snapshots) == 1 and res.snapshots[0][0] == pytest.approx(0.15)
    np.testing.assert_allclose([t for t, _ in entries], ref.times)
    hist = np.genfromtxt(tmp_path / "b.csv", delimiter=",", names=True)
    np.testing.assert_allclose(hist["time"], ref.times)


def test_bad_output_paths_are_refused_before_any_step(tmp_path):
    model, kw = _model()
    (tmp_path / "file").write_text("not a folder")
    calls = _counting(model)
    with pytest.raises(fs.InputError, match="output folder .*file/run"):
        model.run(**kw, output=str(tmp_path / "file" / "run"))
    with pytest.raises(fs.InputError, match="checkpoint file .*file/c.npz"):
        model.run(**kw, checkpoint=str(tmp_path / "file" / "c.npz"))
    (tmp_path / "run").write_text("a file where the series folder goes")
    with pytest.raises(fs.InputError, match="a file of that name is in the way"):
        model.run(**kw, output=str(tmp_path / "run"))
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o555)
    try:
        import os

        if os.geteuid() != 0:  # root writes anywhere
            with pytest.raises(fs.InputError, match="cannot be written"):
                model.run(**kw, output=str(ro / "run"))
    finally:
        ro.chmod(0o755)
    assert calls == []
