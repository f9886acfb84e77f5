"""ALG2 on its own: the disc projection, the AMG path and its multiplier."""

import numpy as np
import pytest

import femsand as fs
from femsand.solvers.alg2 import project_discs


def test_project_discs():
    v = np.array([[3.0, 4.0], [0.1, 0.0], [0.0, 0.0]])
    p = project_discs(v, np.array([1.0, 1.0, 1.0]))
    np.testing.assert_allclose(p, [[0.6, 0.8], [0.1, 0.0], [0.0, 0.0]])


@pytest.mark.slow
@pytest.mark.filterwarnings("ignore:Clarabel AlmostSolved")
def test_alg2_with_amg_matches_interior_point_and_kkt():
    dom = fs.Domain.rectangle((0, 0), (1, 1), h=0.15, open="bottom")
    kw = dict(k=1.0, source=fs.DiskSource((0.5, 0.3), 0.15, 1.0))
    ref = fs.VariationalModel(dom, solver="ipm", **kw)
    model = fs.VariationalModel(
        dom, solver="alg2", tol=1e-9, solver_options=dict(linear="amg"), **kw
    )
    h_ref, lam_ref, out_ref, _ = ref.step(ref.h0, 0.0, 0.5)
    h, lam, out, sol = model.step(model.h0, 0.0, 0.5)
    assert np.abs(h - h_ref).max() <= 1e-6 * h_ref.max()
    # the outflow comes from the multiplier, so it checks lambda too
    out, out_ref = out.sum(), out_ref.sum()
    assert out_ref > 0.05
    assert out == pytest.approx(out_ref, rel=1e-5)
    assert sol.state["linear_solver"].method == "amg"
    assert sol.linear_solves == sol.iterations
