"""Faults a long run meets: SIGTERM and SIGINT, a disk that fills up or turns read-only
during output, two runs on one output, checkpoints that do not fit, unreadable meshes.

Every test asserts what was kept (files meshio reads, a checkpoint that resumes to the
uninterrupted answer) and what was said (a femsand error or a clean exit)."""

import builtins
import errno
import io
import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import meshio
import numpy as np
import pytest

import femsand as fs
from femsand.io.checkpoint import load_checkpoint, save_checkpoint
from femsand.io.vtk import read_pvd

T_END, DT = 1.0, 0.1
ROOT = Path(__file__).resolve().parents[1]


def _model(**kw):
    dom = fs.Domain.rectangle((0, 0), (1, 1), h=0.1, open="bottom")
    args = dict(k=1.0, source=fs.DiskSource((0.5, 0.6), 0.15, 1.0))
    args.update(kw)
    return fs.VariationalModel(dom, **args)


@pytest.fixture(scope="module")
def reference():
    """The uninterrupted run and its surface at every output time."""
    model = _model()
    frames = {0.0: model.h0.copy()}
    res = model.run(T_END, DT, callback=lambda t, h, *a: frames.__setitem__(round(t, 9), h.copy()))
    return res, frames


def _assert_kept(folder: Path, name: str, reference):
    """What a stopped run left: no temporary files, a PVD whose every frame meshio reads
    and equals the uninterrupted run there, a history CSV of the same volumes."""
    res, frames = reference
    assert not list(folder.rglob("*.tmp"))
    if not (folder / f"{name}.pvd").exists():  # the disk was full before the first frame
        return []
    entries = read_pvd(folder / f"{name}.pvd")
    for t, vtu in entries:
        h = meshio.read(vtu).point_data["h"]
        np.testing.assert_allclose(h, frames[round(t, 9)], rtol=0, atol=1e-12)
    csv = folder / f"{name}.csv"
    if csv.exists():
        table = np.genfromtxt(csv, delimiter=",", names=True)
        n = np.atleast_1d(table["time"]).size
        np.testing.assert_allclose(np.atleast_1d(table["volume"]), res.volume[:n], atol=1e-12)
    return entries


def _resume_completes(folder: Path, name: str, reference):
    """Resuming from the checkpoint finishes the run with the uninterrupted answer and a
    complete series."""
    res, _ = reference
    model = _model()
    ck = folder / f"{name}.npz"
    out = model.run(T_END, DT, output=str(folder / name), checkpoint=str(ck), resume=str(ck))
    np.testing.assert_allclose(out.h, res.h, rtol=0, atol=1e-12)
    np.testing.assert_allclose(out.volume, res.volume, rtol=0, atol=1e-12)
    entries = _assert_kept(folder, name, reference)
    np.testing.assert_allclose([t for t, _ in entries], res.times, atol=1e-12)
    assert not list(folder.glob("*.lock"))


# ----------------------------------------------------------------------------- signals
def test_sigterm_between_steps_checkpoints_the_last_step(tmp_path, reference):
    """SIGTERM while a step is being recorded is deferred until the step's files are
    written, then the checkpoint takes that step and the run stops."""
    model = _model()

    def term(t, *a):
        if t > 0.35:
            os.kill(os.getpid(), signal.SIGTERM)

    ck = tmp_path / "run.npz"
    with pytest.raises(fs.Interrupted) as info:
        model.run(T_END, DT, output=str(tmp_path / "run"), checkpoint=str(ck), callback=term)
    e = info.value
    assert (e.signal, e.steps, e.exit_status) == ("SIGTERM", 4, 143)
    assert e.checkpoint == str(ck) and f"the checkpoint {ck} holds step 4" in str(e)
    assert float(load_checkpoint(ck)["t"]) == pytest.approx(0.4)
    assert signal.getsignal(signal.SIGTERM) is signal.SIG_DFL  # handlers restored
    assert len(_assert_kept(tmp_path, "run", reference)) == 5
    _resume_completes(tmp_path, "run", reference)


def test_sigterm_during_a_step_abandons_it(tmp_path, reference):
    """SIGTERM inside a step stops at once; the checkpoint holds the step before."""
    model = _model()
    advance, calls, after_kill = model.advance, [], []

    def advance_and_get_killed(*a, **k):
        out = advance(*a, **k)  # the solvers' memory (warm start, region) moves on
        calls.append(1)
        if len(calls) == 6:
            os.kill(os.getpid(), signal.SIGTERM)
            after_kill.append(1)  # not reached: the handler raises first
        return out

    model.advance = advance_and_get_killed
    with pytest.raises(fs.Interrupted) as info:
        model.run(T_END, DT, output=str(tmp_path / "run"), checkpoint=str(tmp_path / "run.npz"))
    assert info.value.steps == 5 and not after_kill
    assert float(load_checkpoint(tmp_path / "run.npz")["t"]) == pytest.approx(0.5)
    _assert_kept(tmp_path, "run", reference)
    _resume_completes(tmp_path, "run", reference)


def test_sigterm_after_the_last_step_is_not_lost(tmp_path, reference):
    """A stop request while the last step is recorded: the run completes, and the
    signal then reaches the handler that was installed before the run."""
    got = []
    before = signal.signal(signal.SIGTERM, lambda s, f: got.append(s))
    try:
        res = _model().run(
            T_END,
            DT,
            callback=lambda t, *a: t > T_END - 1e-9 and os.kill(os.getpid(), signal.SIGTERM),
        )
    finally:
        handler = signal.signal(signal.SIGTERM, before)
    assert got == [signal.SIGTERM] and handler is not signal.SIG_DFL
    np.testing.assert_allclose(res.h, reference[0].h, atol=1e-12)


CASE = """
[mesh]
file = "{mesh}"
[model]
type = "variational"
k = 1.0
[[sources]]
type = "point"
center = [0.0, 0.0]
rate = 1.0
[time]
t_end = 1.0
dt = 0.02
[output]
folder = "{out}"
name = "cone"
"""


def test_cli_exits_cleanly_on_sigterm_and_resumes(tmp_path, meshes):
    """A batch scheduler's SIGTERM: the CLI writes the checkpoint, says how to go on and
    exits with status 143, without a traceback; the resumed run finishes the series."""
    out = tmp_path / "out"
    case = tmp_path / "cone.toml"
    case.write_text(CASE.format(mesh=meshes / "disk.msh", out=out))
    cmd = [sys.executable, "-m", "femsand.cli", "run", str(case), "--checkpoint-every", "2"]
    env = dict(os.environ, OMP_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1")
    proc = subprocess.Popen(
        cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=env, text=True, cwd=ROOT
    )
    ck = out / "cone.checkpoint.npz"
    deadline = time.time() + 120
    while not ck.exists() and time.time() < deadline and proc.poll() is None:
        time.sleep(0.05)
    proc.send_signal(signal.SIGTERM)
    stdout, stderr = proc.communicate(timeout=120)
    assert proc.returncode == 143, stderr
    assert "stopped by SIGTERM" in stderr and "--resume" in stderr
    assert "Traceback" not in stderr
    kept = read_pvd(out / "cone.pvd")
    assert 1 < len(kept) < 51 and all(meshio.read(p).points.size for _, p in kept)
    assert not list(out.glob("*.lock")) and not list(out.rglob("*.tmp"))
    done = subprocess.run(
        cmd + ["--resume", "--quiet"], capture_output=True, text=True, env=env, cwd=ROOT
    )
    assert done.returncode == 0, done.stderr
    times = [t for t, _ in read_pvd(out / "cone.pvd")]
    np.testing.assert_allclose(times, np.linspace(0.0, 1.0, 51), atol=1e-9)


# ------------------------------------------------------------------------ full disks
class FaultyDisk:
    """Files opened for writing below ``root`` share ``budget`` bytes; the write that
    exceeds it puts what fits and fails with ``error`` (ENOSPC: the disk is full;
    EROFS: the file system turned read-only), and so does every later write or open
    for writing there."""

    def __init__(self, root: Path, budget: int, error: int = errno.ENOSPC):
        self.root, self.budget, self.error = str(root), budget, error
        self.used = 0
        self._open = builtins.open

    def fail(self):
        raise OSError(self.error, os.strerror(self.error))

    def open(self, file, mode="r", *args, **kw):
        writing = isinstance(file, (str, os.PathLike)) and any(c in mode for c in "wax+")
        if writing and os.path.abspath(file).startswith(self.root):
            if self.used >= self.budget:
                self.fail()
            return _Metered(self._open(file, mode, *args, **kw), self)
        return self._open(file, mode, *args, **kw)


class _Metered:
    def __init__(self, f, disk: FaultyDisk):
        self._f, self._disk = f, disk

    def write(self, data):
        d = self._disk
        room = d.budget - d.used
        if len(data) > room:
            self._f.write(data[: max(room, 0)])
            d.used = d.budget
            d.fail()
        d.used += len(data)
        return self._f.write(data)

    def __getattr__(self, name):
        return getattr(self._f, name)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self._f.close()

    def __iter__(self):
        return iter(self._f)


def _run_on(disk, folder: Path, every: int = 2):
    """A full run with output and checkpoints into ``folder``, every file opened through
    the fault-injecting ``disk``."""
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(builtins, "open", disk.open)
        mp.setattr(io, "open", disk.open)
        return _model().run(
            T_END,
            DT,
            output=str(folder / "run"),
            checkpoint=str(folder / "run.npz"),
            checkpoint_every=every,
        )


class FailingFile(FaultyDisk):
    """The ``n``-th file below ``root`` whose name ends with ``suffix`` that is opened for
    writing fails in the middle of its content, with ENOSPC; other files are written."""

    def __init__(self, root: Path, suffix: str, n: int):
        super().__init__(root, budget=10**12)
        self.suffix, self.n = suffix, n

    def open(self, file, mode="r", *args, **kw):
        f = super().open(file, mode, *args, **kw)
        if isinstance(f, _Metered) and str(file).endswith(self.suffix):
            self.n -= 1
            if self.n == 0:
                self.budget = self.used + 100  # full after 100 more bytes
        return f


@pytest.mark.parametrize("suffix", [".vtu.tmp", ".pvd.tmp", ".csv.tmp", ".npz.tmp"])
def test_each_kind_of_output_file_failing(tmp_path, reference, suffix):
    """Whichever file the disk fills in (a frame, the collection, the history, the
    checkpoint), what was kept is complete and the run resumes from the checkpoint."""
    with pytest.raises(fs.OutputError, match="No space left on device") as info:
        _run_on(FailingFile(tmp_path, suffix, 4), tmp_path, every=1)
    assert info.value.path.endswith(suffix[:-4])
    assert "holds step" in str(info.value)
    _assert_kept(tmp_path, "run", reference)
    _resume_completes(tmp_path, "run", reference)


def _output_bytes(tmp_path) -> int:
    """Bytes a complete run with output and checkpoints writes (temporary files too)."""
    disk = FaultyDisk(tmp_path, budget=10**12)
    _run_on(disk, tmp_path)
    return disk.used


@pytest.fixture(scope="module")
def full_run_bytes(tmp_path_factory):
    return _output_bytes(tmp_path_factory.mktemp("measure"))


@pytest.mark.parametrize("fraction", [0.05, 0.3, 0.55, 0.8])
@pytest.mark.parametrize("error", [errno.ENOSPC, errno.EROFS])
def test_disk_full_or_read_only_during_output(tmp_path, reference, full_run_bytes, fraction, error):
    """The disk fills (or turns read-only) part-way: the run stops with an OutputError
    that names the file and says what was kept; every kept file is complete, and the
    checkpoint resumes to the uninterrupted answer once there is room again."""
    with pytest.raises(fs.OutputError) as info:
        _run_on(FaultyDisk(tmp_path, int(fraction * full_run_bytes), error), tmp_path)
    msg = str(info.value)
    assert os.strerror(error) in msg and "Kept:" in msg
    resumable = (tmp_path / "run.npz").exists()
    assert ("resume from the checkpoint" if resumable else "start the run again") in msg
    assert Path(info.value.path).name in msg
    _assert_kept(tmp_path, "run", reference)
    if not (tmp_path / "run.npz").exists():  # full before the first checkpoint
        assert "holds step" not in msg
        _model().run(T_END, DT, output=str(tmp_path / "run"))  # nothing left in the way
        _assert_kept(tmp_path, "run", reference)
    else:
        _resume_completes(tmp_path, "run", reference)


@pytest.fixture
def small_tmpfs(tmp_path):
    """A real, size-limited file system (tmpfs); needs the right to mount."""
    where = tmp_path / "disk"
    where.mkdir()

    def mount(size: int, *options):
        opts = ",".join((f"size={size}",) + options)
        r = subprocess.run(
            ["mount", "-t", "tmpfs", "-o", opts, "tmpfs", str(where)], capture_output=True
        )
        if r.returncode:
            pytest.skip("cannot mount a tmpfs here (needs root)")
        return where

    yield mount
    subprocess.run(["umount", str(where)], capture_output=True)


def test_a_real_full_disk(small_tmpfs, reference, tmp_path):
    """The same on a tmpfs of half the space the run's files take: ENOSPC from the kernel."""
    _model().run(T_END, DT, output=str(tmp_path / "all"), checkpoint=str(tmp_path / "all.npz"))
    pages = sum(-(-f.stat().st_size // 4096) for f in tmp_path.rglob("*") if f.is_file())
    where = small_tmpfs(pages // 2 * 4096)
    with pytest.raises(fs.OutputError, match="No space left on device") as info:
        _model().run(
            T_END,
            DT,
            output=str(where / "run"),
            checkpoint=str(where / "run.npz"),
            checkpoint_every=2,
        )
    assert "Kept:" in str(info.value)
    _assert_kept(where, "run", reference)
    subprocess.run(["mount", "-o", "remount,size=64m", str(where)], check=True)
    _resume_completes(where, "run", reference)


def test_a_read_only_disk_is_refused_before_the_first_step(small_tmpfs):
    where = small_tmpfs(1 << 20, "ro")
    model = _model()
    calls = []
    model.advance = lambda *a, **k: calls.append(1)
    with pytest.raises(fs.InputError, match="cannot be written: Read-only file system"):
        model.run(T_END, DT, output=str(where / "run"))
    with pytest.raises(fs.InputError, match="checkpoint file .* cannot be written"):
        model.run(T_END, DT, checkpoint=str(where / "c.npz"))
    assert not calls


# ---------------------------------------------------------------------------- locks
def test_a_second_run_on_the_same_output_is_refused(tmp_path, reference):
    model, other = _model(), _model()
    seen = []

    def start_another(t, *a):
        if not seen:
            with pytest.raises(fs.InputError, match=r"in use by another run \(pid") as e:
                other.run(T_END, DT, output=str(tmp_path / "run"))
            seen.append(str(e.value))
            with pytest.raises(fs.InputError, match="checkpoint .* in use by another run"):
                other.run(T_END, DT, checkpoint=str(tmp_path / "c.npz"))

    res = model.run(
        T_END,
        DT,
        output=str(tmp_path / "run"),
        checkpoint=str(tmp_path / "c.npz"),
        callback=start_another,
    )
    assert seen and str(os.getpid()) in seen[0]
    np.testing.assert_allclose(res.h, reference[0].h, atol=1e-12)
    assert not list(tmp_path.glob("*.lock"))  # released
    model.run(T_END, DT, output=str(tmp_path / "run"))  # and free again


def _write_lock(path: Path, **owner):
    path.write_text(json.dumps({"since": "earlier", **owner}))


def test_stale_locks_are_taken_over_with_a_warning(tmp_path):
    import socket

    dead = subprocess.run(
        [sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True
    )
    pid = int(dead.stdout)
    lock = tmp_path / "run.lock"
    _write_lock(lock, pid=pid, host=socket.gethostname(), start_ticks=None)
    with pytest.warns(RuntimeWarning, match=f"stale lock .*pid {pid} "):
        _model().run(0.2, DT, output=str(tmp_path / "run"))
    assert not lock.exists()
    if Path("/proc/self/stat").exists():  # a pid reused by a younger process
        _write_lock(lock, pid=os.getpid(), host=socket.gethostname(), start_ticks=1)
        with pytest.warns(RuntimeWarning, match="stale lock"):
            _model().run(0.2, DT, output=str(tmp_path / "run"))


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="needs /proc")
def test_the_lock_of_an_exited_unreaped_process_is_stale(tmp_path):
    """A run killed together with its parent stays a zombie until someone reaps it: it
    still has a pid and a start time, but it is gone."""
    import socket

    from femsand.io.lock import _proc_stat

    child = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(0.3)"])
    ticks = _proc_stat(child.pid)[1]
    deadline = time.time() + 30
    while _proc_stat(child.pid)[0] != "Z" and time.time() < deadline:
        time.sleep(0.02)
    try:
        _write_lock(
            tmp_path / "run.lock", pid=child.pid, host=socket.gethostname(), start_ticks=ticks
        )
        with pytest.warns(RuntimeWarning, match=f"stale lock .*pid {child.pid} "):
            _model().run(0.2, DT, output=str(tmp_path / "run"))
    finally:
        child.wait()


def test_a_lock_from_another_host_is_refused(tmp_path):
    _write_lock(tmp_path / "run.lock", pid=1, host="node-17.cluster")
    with pytest.raises(fs.InputError, match="pid 1 on node-17.cluster.*delete the lock"):
        _model().run(0.2, DT, output=str(tmp_path / "run"))


# ---------------------------------------------------------------------- checkpoints
@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory):
    ck = tmp_path_factory.mktemp("ck") / "run.npz"
    _model().run(0.5, DT, checkpoint=str(ck))
    return ck


def _moved_mesh():
    dom = fs.Domain.rectangle((0, 0), (1, 1), h=0.1, open="bottom")
    p = dom.mesh.p.copy()
    inner = (p[0] > 1e-9) & (p[0] < 1 - 1e-9) & (p[1] > 1e-9) & (p[1] < 1 - 1e-9)
    p[0, inner] += 0.01
    mesh = type(dom.mesh)(p, dom.mesh.t)
    return fs.Domain(mesh, open=lambda x, y: y < 1e-9)


@pytest.mark.parametrize(
    "make, what",
    [
        (lambda: _model(support=lambda x, y: 0.1 * x), "support"),
        (lambda: _model(k=0.9), "k"),
        (lambda: _model(source=fs.DiskSource((0.5, 0.6), 0.15, 2.0)), "source"),
        (lambda: _model(mass="consistent"), "mass"),
        (
            lambda: fs.VariationalModel(_moved_mesh(), source=fs.DiskSource((0.5, 0.6), 0.15, 1.0)),
            "mesh",
        ),
        (
            lambda: fs.VariationalModel(
                fs.Domain.rectangle((0, 0), (1, 1), h=0.1, open="left"),
                source=fs.DiskSource((0.5, 0.6), 0.15, 1.0),
            ),
            "open boundary",
        ),
    ],
)
def test_resume_with_another_model_is_refused(checkpoint, make, what):
    """A checkpoint records what it belongs to; resuming anything else names the item."""
    with pytest.raises(fs.InputError, match=f"written for another {what}\\b"):
        make().run(1.0, DT, resume=str(checkpoint))
    _model().run(1.0, DT, resume=str(checkpoint))  # the model that wrote it may


def test_resume_bcre_with_another_nu_is_refused(tmp_path):
    dom = fs.Domain.disk(1.0, h=0.25)
    ck = tmp_path / "b.npz"
    fs.BCREModel(dom, nu=0.2, lam=0.02).run(0.05, checkpoint=str(ck))
    with pytest.raises(fs.InputError, match="another nu than this BCREModel"):
        fs.BCREModel(dom, nu=0.1, lam=0.02).run(0.1, resume=str(ck))


def test_damaged_checkpoints_are_refused(tmp_path, checkpoint):
    data = checkpoint.read_bytes()
    cut = tmp_path / "cut.npz"
    cut.write_bytes(data[: len(data) // 2])
    with pytest.raises(fs.InputError, match=f"cannot read checkpoint {cut}"):
        _model().run(1.0, DT, resume=str(cut))
    d = load_checkpoint(checkpoint)
    d["state:h"] = d["state:h"][:-3]  # arrays that do not fit
    short = tmp_path / "short.npz"
    save_checkpoint(short, d)
    with pytest.raises(fs.InputError, match=r"'h' has shape \(\d+,\)"):
        _model().run(1.0, DT, resume=str(short))


# -------------------------------------------------------------------------- meshes
@pytest.mark.parametrize(
    "name, content, said",
    [
        ("x.msh", "hello\nthis is not a mesh\n", r"as ansys: .*; as gmsh: "),
        ("y.vtu", "garbage", r"as vtu: "),
        ("z.abc", "", r"unknown extension '\.abc'"),
    ],
)
def test_unreadable_meshes_are_named_quietly(tmp_path, capfd, name, content, said):
    path = tmp_path / name
    path.write_text(content)
    with pytest.raises(fs.MeshError, match=f"cannot read mesh file {re.escape(str(path))}.*{said}"):
        fs.Domain.from_file(path)
    out, err = capfd.readouterr()
    assert out == "" and err == ""


def test_truncated_mesh_names_the_reason(tmp_path, meshes, capfd):
    path = tmp_path / "cut.msh"
    path.write_bytes((meshes / "disk.msh").read_bytes()[:3000])
    with pytest.raises(fs.MeshError, match=r"as gmsh: .*\w"):
        fs.Domain.from_file(path)
    assert capfd.readouterr() == ("", "")


def test_cli_reports_an_unreadable_mesh_in_one_line(tmp_path, capfd):
    from femsand.cli import main

    bad = tmp_path / "x.msh"
    bad.write_text("not a mesh")
    assert main(["info", str(bad)]) == 2
    out, err = capfd.readouterr()
    assert err.startswith("femsand: error: cannot read mesh file") and err.count("\n") == 1
    assert out == ""
