"""femsand: finite-element simulation of growing and flowing sand-pile surfaces.

Two models on unstructured triangle meshes:

* :class:`VariationalModel` -- the critical-slope model of pile growth as an
  evolutionary variational inequality (Prigozhin), solved as one cone-constrained
  projection per implicit step; the multiplier is the surface flux.
* :class:`BCREModel` -- the modified BCRE model (height ``h`` and rolling layer ``m``,
  parameters nu, lam, eps_h, eps_m), stabilised P1, implicit adaptive Newton steps;
  it tends to the variational model as nu -> 0.

Typical use::

    import femsand as fs
    dom = fs.Domain.disk(radius=1.0, h=0.03)
    model = fs.VariationalModel(dom, k=1.0, support=0.0,
                                source=fs.PointSource((0.0, 0.0), rate=1.0))
    result = model.run(t_end=1.0, dt=0.05, output="out/cone")
"""

from femsand.analysis import analytic, diagnostics
from femsand.analysis.refinement import RefinementTable, refinement_study
from femsand.errors import (
    BoundaryError,
    CaseError,
    ConvergenceError,
    FemsandError,
    InputError,
    Interrupted,
    MeshError,
    OutputError,
    SolverFallbackWarning,
    SweepError,
)
from femsand.inputs.sources import (
    DiskSource,
    FunctionSource,
    MovingSource,
    NoSource,
    PointSource,
    Source,
    SourceSum,
    TimeWindow,
    UniformSource,
)
from femsand.io.bundled import bundled_mesh
from femsand.mesh.domain import Domain
from femsand.mesh.grid import grid_domain
from femsand.models.bcre import BCREModel, BCREResult
from femsand.models.variational import VariationalModel, VariationalResult
from femsand.run.cluster import sweep
from femsand.run.events import Event
from femsand.run.results import RunResult
from femsand.run.sweep_table import SweepTable
from femsand.viz import animate, plot_history, plot_profile, plot_surface

__version__ = "0.1.0"

__all__ = [
    "Domain",
    "grid_domain",
    "bundled_mesh",
    "VariationalModel",
    "VariationalResult",
    "BCREModel",
    "BCREResult",
    "RunResult",
    "Source",
    "PointSource",
    "DiskSource",
    "UniformSource",
    "FunctionSource",
    "NoSource",
    "SourceSum",
    "MovingSource",
    "TimeWindow",
    "Event",
    "FemsandError",
    "InputError",
    "MeshError",
    "BoundaryError",
    "ConvergenceError",
    "OutputError",
    "Interrupted",
    "SolverFallbackWarning",
    "plot_surface",
    "plot_profile",
    "plot_history",
    "animate",
    "refinement_study",
    "RefinementTable",
    "sweep",
    "SweepTable",
    "SweepError",
    "CaseError",
    "analytic",
    "diagnostics",
    "__version__",
]
