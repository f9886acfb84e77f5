"""Bad or odd command lines, as a user types them: every one exits with status 2 and
a last line ``femsand...: error: ...`` on stderr, without a Python traceback, before
anything is computed or written."""

import contextlib
import io

import pytest
from conftest import BIN_CASE

import femsand as fs
from femsand.cli import main

BIN = fs.bundled_mesh("bin").as_posix()
CASE = BIN_CASE.format(mesh=BIN)  # the small bin case of the other CLI tests
PVD = '<?xml version="1.0"?><VTKFile type="Collection"><Collection></Collection></VTKFile>'
FILES = {
    "ok.toml": CASE,
    "bad_syntax.toml": "[mesh\nfile = 3",
    "empty.toml": "",
    "notes.txt": "hello",
    "afile": "x",
    "bad.vtu": "<VTKFile>",
    "bad.pvd": "not xml",
    "empty.pvd": PVD,
    "bad.msh": "$MeshFormat\ngarbage",
}
VARY = ["sweep", "ok.toml", "--vary", "model.k=0.5"]
BAD = [
    [],
    ["nosuch"],
    ["--nosuch"],
    ["demo", "--steps", "0"],
    ["demo", "--steps", "x"],
    ["demo", "--solver", "nope", "--quiet", "--out", "d1"],
    ["demo", "--out", "afile"],
    ["demo", "--out", "afile/sub"],
    ["demo", "--bogus"],
    ["run"],
    ["run", "missing.toml"],
    ["run", "bad_syntax.toml"],
    ["run", "empty.toml"],
    ["run", "notes.txt"],
    ["run", "adir"],
    ["run", "ok.toml", "--out", "afile"],
    ["run", "ok.toml", "--checkpoint-every", "-1"],
    ["run", "ok.toml", "--resume", "--out", "fresh"],
    ["run", "ok.toml", "--typo"],
    ["sweep", "ok.toml"],
    ["sweep", "ok.toml", "--vary", "model.k"],
    ["sweep", "ok.toml", "--vary", "modl.k=1"],
    ["sweep", "ok.toml", "--vary", "model.k=-1"],
    ["sweep", "ok.toml", "--vary", "model.k=a,b"],
    [*VARY, "--workers", "0"],
    ["sweep", "missing.toml", "--vary", "model.k=1"],
    [*VARY, "--scheduler", "tcp://127.0.0.1:1", "--timeout", "1"],
    [*VARY, "--out", "afile"],
    ["converge", "missing.toml"],
    ["converge", "ok.toml", "--levels", "0"],
    ["converge", "ok.toml", "--out", "afile"],
    ["render"],
    ["render", "missing.pvd", "--png", "x.png"],
    ["render", "bad.vtu", "--png", "x.png"],
    ["render", "bad.pvd", "--png", "x.png"],
    ["render", "empty.pvd", "--png", "x.png"],
    ["render", "notes.txt", "--png", "x.png"],
    ["render", "adir", "--png", "x.png"],
    ["render", "bad.vtu"],
    ["render", "bad.vtu", "--color-by", "nope"],
    ["info"],
    ["info", "missing.msh"],
    ["info", "bad.msh"],
    ["info", "notes.txt"],
    ["info", BIN, "--open", "spout"],
    ["info", BIN, "--wall", "nothing"],
    ["info", "adir"],
]


@pytest.fixture
def folder(tmp_path, monkeypatch):
    for name, text in FILES.items():
        (tmp_path / name).write_text(text)
    (tmp_path / "adir").mkdir()
    monkeypatch.chdir(tmp_path)
    return tmp_path


@pytest.mark.parametrize("argv", BAD, ids=" ".join)
def test_a_bad_command_line_exits_2_with_one_error_line(argv, folder):
    before = sorted(p.name for p in folder.rglob("*"))
    err = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        try:
            code = main(argv)
        except SystemExit as exc:  # argparse's own errors
            code = exc.code
    text = err.getvalue()
    last = text.strip().splitlines()[-1]
    assert code == 2 and "Traceback" not in text, text
    assert last.startswith("femsand") and ": error: " in last, text
    # nothing was written: no output folder, no half-written file
    assert sorted(p.name for p in folder.rglob("*")) == before


def test_there_are_forty_of_them():
    assert len(BAD) >= 40
