"""Case files: every shipped case runs from the command line; errors name the key."""

from pathlib import Path

import meshio
import numpy as np
import pytest

from femsand.cli import main
from femsand.io.case import CaseError, load_case
from femsand.io.vtk import read_pvd

CASES = sorted((Path(__file__).resolve().parents[1] / "examples" / "cases").glob("*.toml"))


@pytest.mark.slow
@pytest.mark.parametrize("case", CASES, ids=lambda p: p.stem)
def test_shipped_case_runs_from_the_cli(case, tmp_path, capsys):
    assert main(["run", str(case), "--out", str(tmp_path), "--quiet"]) == 0
    out = capsys.readouterr().out
    line = [s for s in out.splitlines() if s.startswith("mass balance")][0]
    assert float(line.rsplit("relative error", 1)[1].strip(" )")) < 1e-8
    pvd = tmp_path / f"{case.stem}.pvd"
    c = load_case(case)
    entries = read_pvd(pvd)
    assert entries[-1][0] == pytest.approx(c.time["t_end"])
    hist = np.genfromtxt(tmp_path / f"{case.stem}.csv", delimiter=",", names=True)
    assert len(hist) == len(entries)
    parts = [n for n in hist.dtype.names if n.startswith("outflow")]
    assert np.allclose(sum(hist[n] for n in parts[1:]), hist["outflow"], rtol=1e-10, atol=1e-14)
    # independent of the balance: the inflow is what the sources deliver, the outflow
    # never decreases, and the final surface is admissible (the BCRE model's upwinded
    # exchange holds the slope to k (1 + O(1/p)), p = 1000)
    assert np.all(np.diff(hist["outflow"]) >= -1e-12)
    last = meshio.read(entries[-1][1])
    slope, k = last.cell_data["slope"][0], last.cell_data["k"][0]
    if "covered" in last.cell_data:  # bare faces and contact lines keep their slope
        covered = last.cell_data["covered"][0] > 0.5
        assert covered.any()
        slope, k = slope[covered], k[covered]
    assert np.all(slope <= k * (1.01 if c.model.get("type") == "bcre" else 1 + 1e-6))
    assert last.point_data["thickness"].min() >= -1e-9


def test_resume_from_cli_continues_an_interrupted_series(tmp_path, capsys, monkeypatch):
    import femsand as fs

    case = [c for c in CASES if c.stem == "roof"][0]
    args = ["run", str(case), "--quiet", "--checkpoint-every", "3"]
    assert main([*args, "--out", str(tmp_path / "whole")]) == 0
    whole = read_pvd(tmp_path / "whole" / "roof.pvd")
    # Ctrl-C during the eighth step: the run checkpoints the seventh and stops
    advance = fs.VariationalModel.advance

    def interrupted(self, state, t, dt, estimate=False):
        if t > 0.65:
            raise KeyboardInterrupt
        return advance(self, state, t, dt, estimate)

    monkeypatch.setattr(fs.VariationalModel, "advance", interrupted)
    out = tmp_path / "cut"
    assert main([*args, "--out", str(out)]) == 130
    assert "continue with" in capsys.readouterr().err
    assert len(read_pvd(out / "roof.pvd")) < len(whole)
    monkeypatch.setattr(fs.VariationalModel, "advance", advance)
    assert main([*args, "--out", str(out), "--resume"]) == 0
    resumed = read_pvd(out / "roof.pvd")
    assert [t for t, _ in resumed] == [t for t, _ in whole]
    h = [meshio.read(f).point_data["h"] for _, f in (resumed[-1], whole[-1])]
    np.testing.assert_allclose(h[0], h[1], rtol=0, atol=1e-12)


def _write(tmp_path, text):
    p = tmp_path / "case.toml"
    p.write_text(text)
    return p


BASE = """
[mesh]
shape = "disk"
h = 0.2
[model]
k = 1.0
[[sources]]
type = "point"
center = [0.0, 0.0]
rate = 1.0
[time]
t_end = 0.2
dt = 0.1
"""


@pytest.mark.parametrize(
    "edit, message",
    [
        (
            ("h = 0.2", "h = 0.2\nradus = 1.0"),
            "[mesh].radus: unknown key (expected one of: file, shape, radius, center, lower, "
            "upper, "
            "h, open, wall, refine)",
        ),
        (("k = 1.0", "k = -1.0"), "[model].k: expected a number > 0, got -1.0"),
        (("k = 1.0", 'k = "steep"'), "[model].k: expected a finite number, got 'steep'"),
        (("rate = 1.0", "rate = -2.0"), "[[sources]][0].rate: expected a number >= 0, got -2.0"),
        (
            ('type = "point"', 'type = "hose"'),
            "[[sources]][0].type: expected one of point, disk, uniform, moving, got 'hose'",
        ),
        (("center = [0.0, 0.0]\n", ""), "[[sources]][0].center: missing (required)"),
        (("dt = 0.1", "dt = 0"), "[time].dt: expected a number > 0, got 0"),
        (("dt = 0.1", ""), "[time].dt: missing (required for the variational model)"),
        (
            ('shape = "disk"', 'shape = "hexagon"'),
            "[mesh].shape: expected 'disk' or 'rectangle', got 'hexagon'",
        ),
        (('shape = "disk"\n', 'file = "nowhere.msh"\n'), "[mesh].file: mesh file not found"),
        (("k = 1.0", "k = 1.0\nnu = 0.1"), "[model].nu: only for type = 'bcre'"),
        (("[time]", "[tiem]"), "case.tiem: unknown key"),
        (
            ("k = 1.0", 'k = 1.0\nsupport = {field = "h0"}'),
            "[model].support.field: needs a mesh file ([mesh].file)",
        ),
        (
            ("k = 1.0", "k = 1.0\nsupport = {radius = [0.0, 0.5, 0.4], height = [0, 1, 2]}"),
            "[model].support.radius: expected increasing distances >= 0",
        ),
        (
            ("k = 1.0", "k = 1.0\nsupport = {radius = [0.0, 0.5], height = [0.0]}"),
            "[model].support: radius and height must have the same length (2 != 1)",
        ),
        (
            ("k = 1.0", 'k = 1.0\nsupport = {file = "h0.npy", offset = 1.0}'),
            "[model].support.offset: unknown key (expected one of: file)",
        ),
        (
            (
                "h = 0.2\n[model]\nk = 1.0",
                'h = 0.2\nrefine = 1\n[model]\nk = 1.0\nsupport = {file = "h0.npy"}',
            ),
            "[model].support.file: a support given per node cannot be refined",
        ),
    ],
)
def test_case_errors_name_the_key(tmp_path, edit, message):
    text = BASE.replace(*edit, 1)
    with pytest.raises(CaseError) as err:
        load_case(_write(tmp_path, text))
    assert message in str(err.value)
    assert str(tmp_path / "case.toml") in str(err.value)


def test_unknown_boundary_group_fails_before_output(tmp_path, capsys):
    p = _write(tmp_path, BASE.replace("h = 0.2", 'h = 0.2\nopen = "spout"'))
    assert main(["run", str(p), "--out", str(tmp_path / "o"), "--quiet"]) == 2
    assert "unknown boundary group(s) ['spout']" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


def test_invalid_toml_is_reported(tmp_path):
    with pytest.raises(CaseError, match="not valid TOML"):
        load_case(_write(tmp_path, "[mesh\nfile = 1"))


def test_source_windows_in_case_files(tmp_path):
    text = BASE.replace(
        'type = "point"\ncenter = [0.0, 0.0]\nrate = 1.0',
        'type = "moving"\npath = [[-0.3, 0.0], [0.3, 0.0]]\nspeed = 1.0\n'
        "rate = 2.0\nstart = 0.1\nstop = 0.15",
    ).replace("t_end = 0.2", "t_end = 0.3")
    case = load_case(_write(tmp_path, text))
    res = case.make_model(case.domain()).run(**case.run_kwargs(None))
    assert res.inflow[-1] == pytest.approx(2.0 * 0.05, rel=1e-12)


def _hopper(x, y):
    return 2.5 * np.maximum(np.hypot(x, y) - 0.3, 0.0)


def test_steep_supports_as_a_mesh_field_a_npy_file_and_a_radial_profile(tmp_path, capsys):
    # one support three ways on one mesh file: the point data of the mesh, a .npy file of
    # nodal values and a radial profile give the same model and the same run
    import femsand as fs

    dom = fs.Domain.disk(1.0, h=0.15)
    p = dom.mesh.p
    h0 = _hopper(*p)
    pts = np.column_stack((p.T, np.zeros(dom.nnodes)))
    meshio.Mesh(pts, [("triangle", dom.mesh.t.T)], point_data={"h0": h0}).write(
        tmp_path / "hopper.vtu"
    )
    np.save(tmp_path / "h0.npy", h0)
    text = BASE.replace('shape = "disk"\nh = 0.2', 'file = "hopper.vtu"\nopen = "all"').replace(
        "k = 1.0", "k = 0.7\nsupport = SUPPORT"
    )
    supports = {
        "field": '{field = "h0"}',
        "file": '{file = "h0.npy"}',
        "radial": "{radius = [0.0, 0.3, 1.0], height = [0.0, 0.0, 1.75]}",
    }
    runs = {}
    for name, sup in supports.items():
        case = load_case(_write(tmp_path, text.replace("SUPPORT", sup)))
        d = case.domain()
        model = case.make_model(d)
        # the mesh file's node order is the domain's: the support is the hopper's
        np.testing.assert_allclose(model.h0, _hopper(*d.mesh.p), rtol=0, atol=1e-12)
        assert model.faces.steep.any()
        runs[name] = model.run(**case.run_kwargs(None))
    for name in ("file", "radial"):
        np.testing.assert_allclose(runs[name].h, runs["field"].h, rtol=0, atol=1e-12)
    assert runs["field"].balance_error.max() < 1e-8 and runs["field"].bare.any()
    # and the CLI runs it
    p = _write(tmp_path, text.replace("SUPPORT", supports["field"]))
    assert main(["run", str(p), "--out", str(tmp_path / "o"), "--quiet"]) == 0


def test_nodal_supports_that_do_not_fit_the_mesh_are_refused(tmp_path):
    import femsand as fs

    dom = fs.Domain.disk(1.0, h=0.3)
    pts = np.column_stack((dom.mesh.p.T, np.zeros(dom.nnodes)))
    meshio.Mesh(pts, [("triangle", dom.mesh.t.T)], point_data={"h0": pts[:, 0]}).write(
        tmp_path / "m.vtu"
    )
    np.save(tmp_path / "short.npy", np.zeros(dom.nnodes - 1))
    text = BASE.replace('shape = "disk"\nh = 0.2', 'file = "m.vtu"\nopen = "all"')
    for sup, message in (
        ('{field = "depth"}', "the mesh file has no point data 'depth' (it has: h0)"),
        ('{file = "short.npy"}', f"expected one value per mesh node ({dom.nnodes})"),
        ('{file = "none.npy"}', "[model].support.file: cannot read"),
    ):
        case = load_case(_write(tmp_path, text.replace("k = 1.0", f"k = 1.0\nsupport = {sup}")))
        with pytest.raises(CaseError) as err:
            case.make_model(case.domain())
        assert message in str(err.value)
