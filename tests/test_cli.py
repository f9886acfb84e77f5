import numpy as np
import pytest

from femsand.cli import main
from femsand.io.bundled import bundled_mesh


def test_info_prints_parts(capsys):
    assert main(["info", str(bundled_mesh("bin"))]) == 0
    out = capsys.readouterr().out
    assert "triangles: 1872" in out and "wall (Gamma2)" in out and "smallest angle" in out


def test_info_reports_bad_group_as_error(capsys):
    assert main(["info", str(bundled_mesh("bin")), "--open", "spout"]) == 2
    assert "unknown boundary group(s) ['spout']" in capsys.readouterr().err


def test_demo_runs_and_balances(tmp_path, capsys):
    assert main(["demo", "--out", str(tmp_path), "--steps", "3", "--quiet"]) == 0
    out = capsys.readouterr().out
    assert "mass balance" in out and (tmp_path / "cone.pvd").is_file()
    line = [s for s in out.splitlines() if "relative error" in s][0]
    assert float(line.rsplit("relative error", 1)[1].strip(" )")) < 1e-8
    apex = [s for s in out.splitlines() if s.startswith("apex height")][0]
    assert abs(float(apex.split("relative difference")[1].split(")")[0])) < 0.05
    assert len(list((tmp_path / "cone").glob("step_*.vtu"))) == 4


def test_render_writes_png_and_gif(tmp_path, capsys):
    from PIL import Image

    assert main(["demo", "--out", str(tmp_path), "--steps", "2", "--quiet"]) == 0
    pvd = tmp_path / "cone.pvd"
    assert (
        main(
            [
                "render",
                str(pvd),
                "--png",
                str(tmp_path / "c.png"),
                "--gif",
                str(tmp_path / "c.gif"),
                "--color-by",
                "flux",
            ]
        )
        == 0
    )
    img = np.asarray(Image.open(tmp_path / "c.png").convert("L"), dtype=float)
    assert img.std() > 5
    assert Image.open(tmp_path / "c.gif").n_frames == 3
    assert main(["render", str(tmp_path / "missing.pvd"), "--png", str(tmp_path / "x.png")]) == 2


@pytest.mark.parametrize(
    "argv",
    [
        ["demo", "--steps", "0"],
        ["demo", "--steps", "-2"],
        ["demo", "--steps", "many"],
        ["run", "case.toml", "--checkpoint-every", "0"],
        ["sweep", "case.toml", "--workers", "0"],
        ["converge", "case.toml", "--levels", "-1"],
    ],
)
def test_counts_below_one_are_refused_before_anything_runs(argv, capsys):
    with pytest.raises(SystemExit) as exc:
        main(argv)
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert err.startswith("femsand ") and "error: argument" in err and "Traceback" not in err


def test_version_and_help_name_both_models(capsys):
    import femsand as fs

    with pytest.raises(SystemExit) as exc:
        main(["--version"])
    assert exc.value.code == 0 and capsys.readouterr().out.strip() == f"femsand {fs.__version__}"
    with pytest.raises(SystemExit):
        main(["--help"])
    assert "BCRE" in capsys.readouterr().out
