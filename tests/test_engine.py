"""The run engine with a third model written only as its step and its fields: the heat
equation dh/dt = Delta h + w (h = 0 on the open boundary), as docs/extending.md shows."""

import numpy as np
import pytest
import scipy.sparse as sp
import scipy.sparse.linalg as spla

import femsand as fs
from femsand.analysis import diagnostics
from femsand.mesh.p1 import p1_space
from femsand.run.engine import ModelProtocol, StepOutcome, run_model
from femsand.run.events import Configuration
from femsand.run.results import RunResult


class HeatModel:
    """Backward Euler and P1 (lumped mass) for dh/dt = Delta h + w, h = 0 on Gamma1."""

    name = "heat"
    adaptive = True
    history_columns = ()

    def __init__(self, domain, source=1.0):
        self.space = p1_space(domain.mesh)
        self.h0 = np.zeros(self.space.nnodes)
        self.V = self.space.node_volumes()
        self.initial_configuration = Configuration(
            domain, np.ones(domain.ntriangles), fs.inputs.sources.as_source(source)
        )
        self.configure(self.initial_configuration)

    # what every model supplies ------------------------------------------------------
    def check_configuration(self, cfg, when=""):
        pass

    def configure(self, cfg):
        self.domain, self.source = cfg.domain, cfg.source
        self.fixed = cfg.domain.open_nodes

    def begin_run(self):
        pass

    def initial_state(self):
        return {"h": self.h0.copy()}

    def _solve(self, h, t, dt):
        S, f = self.space, self.fixed
        F = self.source.load(S, t + dt)
        A = (sp.diags(self.V) + dt * S.K).tolil()
        rhs = self.V * h + dt * F
        A[f, :] = 0.0
        A[f, f] = 1.0
        rhs[f] = 0.0
        h1 = spla.spsolve(A.tocsr(), rhs)
        # what left through Gamma1: minus the reaction of the Dirichlet rows
        reaction = self.V * (h1 - h) + dt * (S.K @ h1) - dt * F
        out = np.zeros_like(h)
        out[f] = -reaction[f]
        return h1, F, out

    def advance(self, state, t, dt, estimate=False):
        h = state["h"]
        h1, F, out = self._solve(h, t, dt)
        error = np.nan
        if estimate:  # Euler against trapezoid: dt / 2 |f(h1) - f(h)|, tol 1e-3
            K = self.space.K
            e = 0.5 * dt * (K @ (h1 - h)) / self.V
            e[self.fixed] = 0.0
            error = float(np.sqrt(self.V @ e**2) / (1e-3 * max(np.sqrt(self.V @ h1**2), 1e-12)))
        return StepOutcome(
            state={"h": h1},
            error=error,
            inflow=float(dt * F.sum()),
            outflow=out,
            iterations=1,
            linear_solves=1,
        )

    def record(self, state):
        vol = diagnostics.volume(self.space, state["h"])
        return {"volume": vol, "stored_volume": vol, "max_slope_ratio": np.nan}

    def fields(self, state, outcome=None):
        return {"h": state["h"]}, {"slope": diagnostics.slope(self.space, state["h"])}

    def callback_args(self, state):
        return (state["h"],)

    def snapshot(self, state):
        return (state["h"].copy(),)

    def solver_memory(self):
        return {}

    def restore_solver_memory(self, memory):
        pass

    def make_result(self, *, state, **run):
        return RunResult(h=state["h"], h0=self.h0, domain=self.initial_configuration.domain, **run)


@pytest.fixture(scope="module")
def disc():
    return fs.Domain.disk(1.0, h=0.1)


def test_third_model_reaches_the_exact_steady_state(disc):
    # -Delta h = 1 on the unit disc, h = 0 on the circle: h = (1 - r^2) / 4
    res = run_model(HeatModel(disc), t_end=3.0, dt=0.1)
    x, y = disc.mesh.p
    exact = (1 - x**2 - y**2) / 4
    assert np.abs(res.h - exact).max() < 5e-3  # O(h^2) at h = 0.1
    # steady: everything that falls leaves, at the rate |Omega| w
    rate = (res.outflow[-1] - res.outflow[-2]) / 0.1
    assert rate == pytest.approx(disc.area, rel=1e-3)
    assert res.balance_error.max() < 1e-10
    assert list(res.outflow_by_part) == list(disc.groups)


def test_third_model_is_first_order_in_time(disc):
    # self-convergence of backward Euler at t = 0.2: the differences between successive
    # halvings of the step halve too
    h = [run_model(HeatModel(disc), t_end=0.2, dt=0.2 / n).h for n in (5, 10, 20, 40)]
    diffs = [np.abs(a - b).max() for a, b in zip(h[:-1], h[1:])]
    orders = np.log2(np.array(diffs[:-1]) / diffs[1:])
    assert np.all((orders > 0.8) & (orders < 1.3)), orders


def test_third_model_gets_events_adaptive_steps_and_checkpoints(disc, tmp_path):
    model = HeatModel(disc)
    kw = dict(t_end=1.0, events=[fs.Event(0.5, source=None)], save_at=[0.25])
    ref = run_model(model, **kw)
    # the source stops at 0.5: the inflow stops exactly there, then the pile decays
    i = int(np.searchsorted(ref.times, 0.5))
    assert ref.times[i] == pytest.approx(0.5, abs=1e-12)
    assert ref.inflow[-1] == pytest.approx(0.5 * disc.area, rel=1e-12)
    assert ref.volume[-1] < 0.5 * ref.volume[i]
    assert ref.accepted > 5 and np.all(ref.error_estimates <= 1.0)
    assert len(ref.snapshots) == 1 and ref.snapshots[0][0] == pytest.approx(0.25)

    def stop(t, h):
        if t > 0.6:
            raise KeyboardInterrupt

    ck = str(tmp_path / "heat.npz")
    with pytest.raises(KeyboardInterrupt):
        run_model(model, **kw, checkpoint=ck, callback=stop, output=str(tmp_path / "heat"))
    res = run_model(model, **kw, resume=ck, output=str(tmp_path / "heat"))
    np.testing.assert_allclose(res.times, ref.times, rtol=0, atol=1e-14)
    np.testing.assert_allclose(res.h, ref.h, rtol=0, atol=1e-13)
    np.testing.assert_allclose(res.outflow, ref.outflow, rtol=0, atol=1e-13)
    assert len(res.snapshots) == 1


class FragileHeatModel(HeatModel):
    """The heat model whose solver 'fails' on steps longer than ``limit`` (a Newton
    iteration that does not converge there)."""

    def __init__(self, domain, limit):
        super().__init__(domain)
        self.limit = limit

    def advance(self, state, t, dt, estimate=False):
        if dt > self.limit:
            return StepOutcome(state=state, converged=False, iterations=15)
        return super().advance(state, t, dt, estimate)


def test_a_failed_solve_caps_the_adaptive_steps(disc, monkeypatch, tmp_path):
    import dataclasses

    from femsand.run import engine, schedule

    @dataclasses.dataclass
    class Uncapped(schedule.AdaptiveSteps):
        cap_fraction: float = 1e9

    kw = dict(t_end=2.0, dt_max=0.5)
    capped = run_model(FragileHeatModel(disc, limit=0.05), **kw)
    # after the first failure no step goes beyond the cap again until it has relaxed
    # above the limit: the failures stay few, and no accepted step is longer than the limit
    assert np.diff(capped.times).max() <= 0.05 * (1 + 1e-12)
    monkeypatch.setattr(engine, "AdaptiveSteps", Uncapped)
    uncapped = run_model(FragileHeatModel(disc, limit=0.05), **kw)
    assert capped.rejected < uncapped.rejected / 2, (capped.rejected, uncapped.rejected)
    monkeypatch.undo()
    # the cap is part of the checkpoint: a resumed run takes the same steps

    def stop(t, h):
        if t > 1.0:
            raise KeyboardInterrupt

    ck = str(tmp_path / "fragile.npz")
    with pytest.raises(KeyboardInterrupt):
        run_model(FragileHeatModel(disc, limit=0.05), **kw, checkpoint=ck, callback=stop)
    res = run_model(FragileHeatModel(disc, limit=0.05), **kw, resume=ck)
    np.testing.assert_allclose(res.times, capped.times, rtol=0, atol=1e-14)
    np.testing.assert_allclose(res.h, capped.h, rtol=0, atol=1e-13)


def test_every_model_provides_the_engine_interface(disc):
    heat = HeatModel(disc)
    heat.configure(heat.initial_configuration)
    for model in (heat, fs.VariationalModel(disc), fs.BCREModel(disc, nu=0.1, lam=0.01)):
        assert isinstance(model, ModelProtocol), type(model).__name__
    # an object without a step is not a model of the engine
    assert not isinstance(object(), ModelProtocol)
