"""Tests of the augmented-Lagrangian / semismooth Newton backend :mod:`femsand.solvers.al`."""

from __future__ import annotations

import numpy as np
import pytest
from projection_cases import CASES, check_kkt

from femsand.errors import ConvergenceError
from femsand.solvers.al import default_al_penalty, solve_al


# cold starts; the sloped support is covered warm-started (from the previous surface, as
# VariationalModel runs it) by tests/test_vi.py: cold, its inner Newton iteration stalls
@pytest.mark.parametrize("case", [c for c in CASES if c != "square_sloped"])
def test_al_agrees_with_clarabel(case, request, clarabel_refs):
    prob = request.getfixturevalue(case)
    ref = clarabel_refs[case]
    sol = solve_al(prob, tol=1e-9)
    assert sol.residuals["primal"] <= 1e-9 and sol.residuals["dual"] <= 1e-9
    assert sol.linear_solves >= sol.iterations > 0
    check_kkt(prob, sol)
    assert np.max(np.abs(sol.x - ref.x)) <= 1e-6 * np.max(np.abs(ref.x))
    # G^T A lam is unique (lam itself is not)
    div = prob.stationarity_residual(np.zeros(prob.n), sol.lam)
    div_ref = prob.stationarity_residual(np.zeros(prob.n), ref.lam)
    assert np.max(np.abs(div - div_ref)) <= 1e-6 * np.max(np.abs(div_ref))


def test_al_warm_start_from_the_solution_needs_no_newton_step(disk_open):
    sol = solve_al(disk_open, tol=1e-9)
    again = solve_al(disk_open, tol=1e-9, warm=sol.state)
    assert again.state["cache"] is sol.state["cache"]
    assert again.iterations <= 1
    assert np.max(np.abs(again.x - sol.x)) <= 1e-8 * np.max(np.abs(sol.x))


def test_al_raises_with_the_residual_reached(disk_open):
    with pytest.raises(ConvergenceError, match="constraint residual") as info:
        solve_al(disk_open, tol=1e-9, max_iter=3)
    assert info.value.iterations == 3
    assert info.value.residual > 1e-9


def test_al_rejects_a_bad_penalty(disk_open):
    for r in (0.0, -1.0, np.nan):
        with pytest.raises(ValueError, match="penalty"):
            solve_al(disk_open, penalty=r)


def test_default_penalty_balances_mass_and_penalty_terms(disk_open):
    r = default_al_penalty(disk_open)
    A = disk_open.area
    dK = disk_open.Gx.multiply(disk_open.Gx).T @ A + disk_open.Gy.multiply(disk_open.Gy).T @ A
    assert np.isclose(r * dK.mean(), disk_open.M.diagonal().mean(), rtol=1e-12)
