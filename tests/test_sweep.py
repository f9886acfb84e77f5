"""Sweep plans: --vary specs, key paths, product / zip and the errors that name the key
path and the value, all before any run (no cluster needed)."""

import math

import numpy as np
import pytest

from femsand.cli import main
from femsand.io.case import CaseError, load_case
from femsand.run.sweep import SweepError, parse_vary, plan_sweep
from femsand.run.sweep_table import SweepTable

pytestmark = pytest.mark.slow


def test_parse_vary_reads_toml_values_and_bare_words():
    v = parse_vary(
        [
            "model.k=0.6, 0.8,1",
            "mesh.open=open,all",
            "sources.0.center=[0.5, 0.5],[0.6,0.4]",
            'model.solver="ipm",al',
            "output.vtk=true,false",
        ]
    )
    assert v["model.k"] == [0.6, 0.8, 1]
    assert v["mesh.open"] == ["open", "all"]
    assert v["sources.0.center"] == [[0.5, 0.5], [0.6, 0.4]]
    assert v["model.solver"] == ["ipm", "al"]
    assert v["output.vtk"] == [True, False]


@pytest.mark.parametrize(
    "spec, message",
    [
        (["model.k"], "--vary 'model.k': expected KEY=VALUE"),
        (["=1,2"], "expected KEY=VALUE"),
        (["model.k=0.6,,0.8"], "--vary model.k: an empty value"),
        (["model.k=0.6,"], "--vary model.k: an empty value"),
        (["model.k=[0.6"], "--vary model.k: cannot read the value '[0.6'"),
        (["model.k=1", "model.k=2"], "--vary model.k: given twice"),
    ],
)
def test_bad_vary_specs_name_the_key(spec, message):
    with pytest.raises(SweepError, match=message.replace("[", r"\[")):
        parse_vary(spec)


def test_product_and_zip(case):
    plan = plan_sweep(case, ["model.k=0.6,0.8,1.0", "sources.0.rate=0.5,1.0"])
    assert plan.keys == ["model.k", "sources.0.rate"] and not plan.zip
    assert [tuple(r.params.values()) for r in plan.runs] == [
        (0.6, 0.5),
        (0.6, 1.0),
        (0.8, 0.5),
        (0.8, 1.0),
        (1.0, 0.5),
        (1.0, 1.0),
    ]
    # the values are put into each run's copy of the case, the case itself is unchanged
    assert plan.runs[3].raw["model"]["k"] == 0.8
    assert plan.runs[3].raw["sources"][0]["rate"] == 1.0
    assert plan.case.raw["model"]["k"] == 0.8 and plan.runs[0].folder == "run_000"
    z = plan_sweep(case, {"model.k": [0.6, 0.8], "time.dt": [0.25, 0.5]}, zip=True)
    assert [tuple(r.params.values()) for r in z.runs] == [(0.6, 0.25), (0.8, 0.5)]
    assert z.runs[1].raw["time"]["dt"] == 0.5
    # a key the case does not set is added to its table, and checked like the others
    t = plan_sweep(case, {"model.tol": [1e-8]})
    assert t.runs[0].raw["model"]["tol"] == 1e-8 and "tol" not in t.case.raw["model"]


@pytest.mark.parametrize(
    "vary, message",
    [
        ({"model.kk": [1.0]}, r"model.kk = 1.0: \[model\].kk: unknown key"),
        ({"model.k": [0.6, -1.0]}, r"model.k = -1.0: \[model\].k: expected a number > 0"),
        ({"model.k": [0.6, "steep"]}, r"model.k = steep: \[model\].k: expected a finite number"),
        ({"modl.k": [1.0]}, r"modl.k: unknown key path: 'modl' is not a table"),
        ({"sources.1.rate": [1.0]}, r"sources.1.rate: sources.1: the case has 1 \[\[sources\]\]"),
        ({"sources.first.rate": [1.0]}, r"sources.first.rate: sources.first: expected an index"),
        ({"sources.rate": [1.0]}, r"sources.rate: vary a key of one \[\[sources\]\] table"),
        ({"model": [1.0]}, r"model: names a whole table"),
        ({"model..k": [1.0]}, r"model..k: not a key path"),
        ({"model.k.x": [1.0]}, r"model.k.x: model.k is a value, not a table"),
        ({"output.folder": ["a"]}, r"output.folder: set by the sweep"),
        ({"time.t_end": []}, r"time.t_end: no values"),
        ({"time.t_end": 2.0}, r"time.t_end: expected a list of values"),
        ({"time.dt": [0.1, math.nan]}, r"time.dt = nan: expected a finite value"),
        ({"sources.0.type": ["jet"]}, r"sources.0.type = jet: \[\[sources\]\]\[0\].type"),
    ],
)
def test_bad_key_paths_and_values_name_themselves(case, vary, message):
    with pytest.raises(SweepError, match=message):
        plan_sweep(case, vary)


def test_combinations_are_checked_too(case):
    # each value is fine alone; together the window ends before it starts
    with pytest.raises(
        SweepError, match=r"run 1 \(sources.0.start = 0.5, sources.0.stop = 0.4\): .*stop"
    ):
        plan_sweep(case, {"sources.0.start": [0.5], "sources.0.stop": [0.6, 0.4]})


def test_zip_needs_equal_lengths(case):
    with pytest.raises(SweepError, match="model.k: 2, time.dt: 3"):
        plan_sweep(case, {"model.k": [0.6, 0.8], "time.dt": [0.1, 0.2, 0.25]}, zip=True)


def test_sweep_table_in_the_case_file(case, tmp_path):
    text = case.read_text() + '[sweep]\nmodel.k = [0.6, 0.8]\n"sources.0.rate" = [0.5, 1.0]\n'
    case.write_text(text)
    c = load_case(case)
    assert c.sweep == {"model.k": [0.6, 0.8], "sources.0.rate": [0.5, 1.0]}
    assert "sweep" not in c.raw and not c.sweep_zip
    assert len(plan_sweep(c).runs) == 4
    # --vary adds keys and replaces the table's values of the same key
    p = plan_sweep(c, ["model.k=1.0", "time.dt=0.5,0.25"])
    assert p.keys == ["model.k", "sources.0.rate", "time.dt"] and len(p.runs) == 4
    case.write_text(text + "zip = true\n")
    z = plan_sweep(load_case(case))
    assert z.zip and [tuple(r.params.values()) for r in z.runs] == [(0.6, 0.5), (0.8, 1.0)]
    # a plain run of the case ignores the sweep
    assert main(["run", str(case), "--out", str(tmp_path / "o"), "--quiet"]) == 0


@pytest.mark.parametrize(
    "table, message",
    [
        ("[sweep]\nmodel.k = 0.6\n", r"\[sweep\].model.k: expected a non-empty list"),
        ("[sweep]\nmodel.k = []\n", r"\[sweep\].model.k: expected a non-empty list"),
        ("[sweep]\nzip = 1\n", r"\[sweep\].zip: expected true or false"),
    ],
)
def test_bad_sweep_tables(case, table, message):
    case.write_text(case.read_text() + table)
    with pytest.raises(CaseError, match=message):
        load_case(case)


def test_shipped_sweep_case():
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "examples" / "cases" / "bin_study.toml"
    plan = plan_sweep(path)
    assert plan.keys == ["model.k", "sources.0.rate"] and len(plan.runs) == 6
    assert plan.name == "bin_study" and plan.runs[5].raw["model"]["k"] == 1.0


def test_nothing_to_vary(case):
    with pytest.raises(SweepError, match="nothing to vary"):
        plan_sweep(case)


def test_function_arguments_are_checked():
    def build(k, rate=1.0):
        raise AssertionError("not called while planning")

    p = plan_sweep(build, {"k": [0.6, 0.8], "rate": [1.0]})
    assert [r.params for r in p.runs] == [{"k": 0.6, "rate": 1.0}, {"k": 0.8, "rate": 1.0}]
    msg = r"angle: not an argument of build \(its arguments: k, rate\)"
    with pytest.raises(SweepError, match=msg):
        plan_sweep(build, {"angle": [30]})


def test_cli_reports_bad_vary_before_running(case, tmp_path, capsys):
    out = tmp_path / "never"
    assert main(["sweep", str(case), "--vary", "model.k=0.6,-2", "--out", str(out)]) == 2
    assert "model.k = -2: [model].k: expected a number > 0, got -2" in capsys.readouterr().err
    assert main(["sweep", str(case), "--vary", "sources.3.rate=1", "--out", str(out)]) == 2
    assert "sources.3.rate: sources.3: the case has 1 [[sources]]" in capsys.readouterr().err
    assert main(["sweep", str(case), "--vary", "model.k", "--out", str(out)]) == 2
    assert "expected KEY=VALUE" in capsys.readouterr().err
    argv = ["sweep", str(case), "--vary", "model.k=1", "--workers", "0", "--out", str(out)]
    with pytest.raises(SystemExit) as exc:
        main(argv)
    assert exc.value.code == 2
    assert "argument --workers: must be at least 1, got 0" in capsys.readouterr().err
    assert not out.exists()  # nothing was written


def test_table_csv_keeps_full_precision_and_plots(tmp_path):
    from PIL import Image

    rows = [
        {"run": i, "k": k, "q": q, "status": "done", "outflow": 1 / 3 + k * q, "seconds": 0.1}
        for i, (k, q) in enumerate((k, q) for k in (0.5, 0.7, 0.9) for q in (1.0, 2.0))
    ]
    rows.append({"run": 6, "k": 1.1, "q": 1.0, "status": "failed", "error": "ConvergenceError: x"})
    tab = SweepTable(["k", "q"], rows)
    path = tab.to_csv(tmp_path / "s.csv")
    back = np.genfromtxt(path, delimiter=",", names=True, dtype=None, encoding=None)
    assert np.array_equal(back["outflow"][:6], [r["outflow"] for r in rows[:6]])
    assert list(back["status"]) == ["done"] * 6 + ["failed"]
    assert np.isnan(tab.column("outflow")[6]) and len(tab.failed) == 1 and len(tab.done) == 6
    assert "run 6 failed: ConvergenceError: x" in str(tab)
    png = tab.plot("k", "outflow", tmp_path / "s.png")
    img = np.asarray(Image.open(png).convert("L"), dtype=float)
    assert img.std() > 5
    with pytest.raises(ValueError, match="no column 'outfow'"):
        tab.plot("k", "outfow", tmp_path / "x.png")
