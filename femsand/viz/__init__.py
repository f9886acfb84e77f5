r"""Pictures of sand-pile surfaces: 3D renderings, profiles, histories and animations.

Every function takes a *source*, which may be

* a result object: anything with ``.domain.mesh`` (an ``skfem.MeshTri``, or ``.mesh``
  directly) and nodal heights ``.h``; ``.h0`` (support), ``.flux`` and ``.m`` (per
  triangle or per node), ``.times``, ``.volume``, ``.inflow``, ``.outflow`` and
  ``.output`` (path of the PVD series written by the run) are used when present.  A
  :class:`femsand.VariationalResult` and :class:`femsand.models.bcre.BCREResult` qualify;
* the path of a ``.pvd`` collection written by ``run(..., output=...)`` (or of the
  series folder next to it), whose steps are picked by ``time_index`` or ``times``;
* the path of one ``.vtu`` step (its time is looked up in the PVD next to its folder).

3D pictures are rendered off screen with pyvista (VTK); profiles and histories are drawn
with matplotlib; animations are written with imageio.  These are the optional extra
``pip install 'femsand[plot]'`` and are imported only when a function needs them.

Functions
---------
plot_surface
    Oblique 3D view of the warped surface ``z = warp * h`` coloured by a field.
plot_profile
    Fields along a segment, by linear interpolation on the P1 mesh.
plot_history
    Volume, inflow and outflow against time.
animate
    Every step of a PVD series rendered into a GIF (or MP4).
render
    What ``femsand render RUN.pvd --png out.png [--gif out.gif]`` calls.

Examples
--------
>>> import femsand as fs
>>> from femsand import viz
>>> model = fs.VariationalModel(fs.Domain.disk(1.0, h=0.1),
...                             source=fs.PointSource((0, 0), 1.0))
>>> res = model.run(0.3, 0.1, output="out/cone")                  # doctest: +SKIP
>>> viz.plot_surface(res, "out/cone.png", color_by="flux")   # doctest: +SKIP
>>> viz.plot_history(res, "out/history.png")                 # doctest: +SKIP
>>> viz.plot_profile("out/cone.pvd", (-1, 0), (1, 0), "out/profile.png",
...                       times="all", exact=fs.analytic.cone)      # doctest: +SKIP
>>> viz.animate("out/cone.pvd", "out/cone.gif")              # doctest: +SKIP
"""

from femsand.viz.animation import animate
from femsand.viz.plots import plot_history, plot_profile
from femsand.viz.render import render
from femsand.viz.snapshots import Snapshot, load_series, load_snapshot
from femsand.viz.style import COLOR_BY, PROFILE_FIELDS
from femsand.viz.surface import plot_surface

__all__ = [
    "COLOR_BY",
    "PROFILE_FIELDS",
    "plot_surface",
    "plot_profile",
    "plot_history",
    "animate",
    "render",
    "load_snapshot",
    "load_series",
    "Snapshot",
]
