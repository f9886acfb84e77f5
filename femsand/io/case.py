"""Case files: one TOML file describes a whole run (mesh, model, sources, times, output).

Every key is checked before any computation; an error names the key path and what
was expected.  Example::

    [mesh]
    file = "../../meshes/bin.msh"     # relative to the case file
    open = "open"                      # group name(s), "all" or "rest"
    wall = "wall"

    [model]
    type = "variational"
    k = 1.0
    support = 0.0                      # a number, {gradient = [gx, gy], offset = c},
                                       # {center = [x, y], radius = [...], height = [...]}
                                       # (radial profile), {field = "h0"} (point data
                                       # of the mesh file) or {file = "h0.npy"} (nodal)

    [[sources]]
    type = "point"                     # point | disk | uniform | moving
    center = [1.0, 0.5]
    rate = 1.0
    stop = 2.0                         # optional time window: start, stop

    [time]
    t_end = 3.0
    dt = 0.1

    [[events]]
    time = 2.5
    open = ["open", "wall"]            # the walls are removed: an avalanche

    [output]
    folder = "out"                     # relative to the working directory
    name = "bin"

    [sweep]                            # only for `femsand sweep`: runs over every
    "model.k" = [0.6, 0.7, 0.8]        # combination of these values (key paths of
    "sources.0.rate" = [0.5, 1.0]      # this file; zip = true pairs the lists)
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from femsand.errors import CaseError
from femsand.models.variational import SOLVERS

__all__ = ["Case", "CaseError", "load_case", "validate", "sweep_table"]

_NUM = (int, float)


@dataclass
class Case:
    """A validated case file."""

    path: Path
    mesh: dict
    model: dict
    sources: list
    time: dict
    events: list
    output: dict
    raw: dict = field(repr=False, default_factory=dict)
    sweep: dict = field(default_factory=dict)
    sweep_zip: bool = False

    # ------------------------------------------------------------ building the run
    def domain(self, refine: int | None = None):
        from femsand.mesh.domain import Domain

        m = self.mesh
        if "file" in m:
            f = Path(m["file"])
            f = f if f.is_absolute() else self.path.parent / f
            dom = Domain.from_file(f, open=m.get("open", "open"), wall=m.get("wall", "wall"))
        elif m["shape"] == "disk":
            dom = Domain.disk(
                m.get("radius", 1.0),
                h=m["h"],
                center=tuple(m.get("center", (0, 0))),
                open=m.get("open"),
                wall=m.get("wall"),
            )
        else:
            dom = Domain.rectangle(
                tuple(m["lower"]),
                tuple(m["upper"]),
                h=m["h"],
                open=m.get("open"),
                wall=m.get("wall"),
            )
        n = m.get("refine", 0) if refine is None else refine
        return dom.refined(n) if n else dom

    def source(self):
        from femsand.inputs import sources as S

        out = []
        for s in self.sources:
            kind = s["type"]
            if kind == "point":
                src = S.PointSource(tuple(s["center"]), s["rate"])
            elif kind == "disk":
                src = S.DiskSource(tuple(s["center"]), s["radius"], s["rate"])
            elif kind == "uniform":
                src = S.UniformSource(s["intensity"])
            else:
                src = S.MovingSource(
                    s["path"],
                    s["speed"],
                    s["rate"],
                    s.get("radius", 0.0),
                    s.get("start", 0.0),
                    s.get("mode", "stop"),
                )
            if "start" in s or "stop" in s:  # off outside [start, stop)
                src = src.between(s.get("start", 0.0), s.get("stop", math.inf))
            out.append(src)
        return S.SourceSum(out) if out else S.NoSource()

    def support(self, domain=None):
        """The support ``h0``: a number, a function ``f(x, y)`` (a plane or a radial
        profile) or, for ``field`` and ``file``, the nodal values on ``domain``."""
        s = self.model.get("support", 0.0)
        if not isinstance(s, dict):
            return float(s)
        if "radius" in s:
            cx, cy = s.get("center", (0.0, 0.0))
            r, z = list(s["radius"]), list(s["height"])
            return lambda x, y: np.interp(np.hypot(x - cx, y - cy), r, z)
        if "field" in s or "file" in s:
            return self._nodal_support(s, domain)
        gx, gy = s.get("gradient", (0.0, 0.0))
        c = s.get("offset", 0.0)
        return lambda x, y: c + gx * x + gy * y

    def _nodal_support(self, s: dict, domain) -> np.ndarray:
        from femsand.mesh.reading import read_mesh_file

        where = "[model].support." + ("field" if "field" in s else "file")
        if "field" in s:
            data = read_mesh_file(self._path(self.mesh["file"])).point_data
            if s["field"] not in data:
                have = ", ".join(sorted(data)) or "none"
                raise CaseError(
                    f"{where}: the mesh file has no point data {s['field']!r} (it has: {have})"
                )
            values = np.asarray(data[s["field"]], dtype=float)
        else:
            f = self._path(s["file"])
            try:
                values = np.asarray(np.load(f, allow_pickle=False), dtype=float)
            except (OSError, ValueError) as exc:
                raise CaseError(f"{where}: cannot read {f} as a .npy array ({exc})") from exc
        if domain is not None and values.shape != (domain.nnodes,):
            raise CaseError(
                f"{where}: expected one value per mesh node ({domain.nnodes}), got shape "
                f"{values.shape} (a support given per node cannot be refined)"
            )
        return values

    def _path(self, name) -> Path:
        f = Path(name)
        return f if f.is_absolute() else self.path.parent / f

    def make_model(self, domain):
        """The model of this case on ``domain`` (a refinement study passes refined ones)."""
        m = self.model
        if m.get("type", "variational") == "variational":
            from femsand.models.variational import VariationalModel

            return VariationalModel(
                domain,
                k=m.get("k", 1.0),
                support=self.support(domain),
                source=self.source(),
                solver=m.get("solver", "auto"),
                tol=m.get("tol"),
            )
        from femsand.models.bcre import BCREModel

        return BCREModel(
            domain,
            k=m.get("k", 1.0),
            nu=m["nu"],
            lam=m.get("lam", 0.0),
            eps_h=m.get("eps_h", 0.0),
            eps_m=m.get("eps_m", 0.0),
            support=self.support(domain),
            source=self.source(),
        )

    def event_list(self):
        from femsand.run.events import Event

        out = []
        for e in self.events:
            kw = {k: e[k] for k in ("k", "open", "wall") if k in e}
            if "source" in e:
                kw["source"] = None
            out.append(Event(e["time"], **kw))
        return out

    def run_kwargs(self, output_prefix: str | None) -> dict:
        kw: dict[str, Any] = dict(t_end=self.time["t_end"], output=output_prefix)
        if "dt" in self.time:
            kw["dt"] = self.time["dt"]
        if self.events:
            kw["events"] = self.event_list()
        return kw

    def output_prefix(self, folder: str | None = None) -> str | None:
        o = self.output
        if not o.get("vtk", True):
            return None
        return str(Path(folder or o.get("folder", "out")) / o.get("name", self.path.stem))


# ------------------------------------------------------------------ validation
def _type_name(v) -> str:
    return {bool: "a boolean", str: "a string", list: "a list", dict: "a table"}.get(
        type(v), "a number" if isinstance(v, _NUM) else type(v).__name__
    )


def _number(v, where, positive=False, nonneg=False):
    if isinstance(v, bool) or not isinstance(v, _NUM) or not math.isfinite(v):
        raise CaseError(f"{where}: expected a finite number, got {v!r}")
    if positive and v <= 0:
        raise CaseError(f"{where}: expected a number > 0, got {v!r}")
    if nonneg and v < 0:
        raise CaseError(f"{where}: expected a number >= 0, got {v!r}")
    return float(v)


def _point(v, where):
    if not isinstance(v, list) or len(v) != 2:
        raise CaseError(f"{where}: expected a point [x, y], got {v!r}")
    return [_number(c, f"{where}[{i}]") for i, c in enumerate(v)]


def _boundary(v, where):
    if isinstance(v, str) or (isinstance(v, list) and all(isinstance(s, str) for s in v)):
        return v
    raise CaseError(
        f"{where}: expected a boundary group name, a list of names, 'all' or 'rest', got {v!r}"
    )


def _support(sup, mesh) -> None:
    """Check ``[model].support``: a number, a plane, a radial profile, a point-data
    field of the mesh file or a .npy file of nodal values."""
    where = "[model].support"
    if not isinstance(sup, dict):
        _number(sup, where)
        return
    if "field" in sup or "file" in sup:
        key = "field" if "field" in sup else "file"
        _keys(sup, (key,), where, required=(key,))
        if not isinstance(sup[key], str) or not sup[key]:
            raise CaseError(f"{where}.{key}: expected a name, got {sup[key]!r}")
        if key == "field" and "file" not in mesh:
            raise CaseError(f"{where}.field: needs a mesh file ([mesh].file)")
        if mesh.get("refine", 0):
            raise CaseError(f"{where}.{key}: a support given per node cannot be refined")
        return
    if "radius" in sup or "height" in sup:
        _keys(sup, ("center", "radius", "height"), where, required=("radius", "height"))
        if "center" in sup:
            _point(sup["center"], f"{where}.center")
        r, z = sup["radius"], sup["height"]
        for name, v in (("radius", r), ("height", z)):
            if not isinstance(v, list) or not v:
                raise CaseError(f"{where}.{name}: expected a list of numbers, got {v!r}")
            for i, c in enumerate(v):
                _number(c, f"{where}.{name}[{i}]")
        if len(r) != len(z):
            raise CaseError(
                f"{where}: radius and height must have the same length ({len(r)} != {len(z)})"
            )
        if r[0] < 0 or any(b <= a for a, b in zip(r, r[1:])):
            raise CaseError(f"{where}.radius: expected increasing distances >= 0, got {r!r}")
        return
    _keys(sup, ("gradient", "offset"), where)
    if "gradient" in sup:
        _point(sup["gradient"], f"{where}.gradient")
    if "offset" in sup:
        _number(sup["offset"], f"{where}.offset")


def _keys(table, allowed, where, required=()):
    if not isinstance(table, dict):
        raise CaseError(f"{where}: expected a table, got {_type_name(table)}")
    for k in table:
        if k not in allowed:
            raise CaseError(f"{where}.{k}: unknown key (expected one of: {', '.join(allowed)})")
    for k in required:
        if k not in table:
            raise CaseError(f"{where}.{k}: missing (required)")


_SOURCE_KEYS = {
    "point": (("type", "center", "rate", "start", "stop"), ("center", "rate")),
    "disk": (("type", "center", "radius", "rate", "start", "stop"), ("center", "radius", "rate")),
    "uniform": (("type", "intensity", "start", "stop"), ("intensity",)),
    "moving": (
        ("type", "path", "speed", "rate", "radius", "start", "stop", "mode"),
        ("path", "speed", "rate"),
    ),
}


def validate(raw: dict, path: Path) -> Case:
    """Check every key of a parsed case file; return the :class:`Case`."""
    _keys(
        raw,
        ("mesh", "model", "sources", "time", "events", "output", "sweep"),
        "case",
        required=("mesh", "model", "time"),
    )
    mesh = raw["mesh"]
    _keys(
        mesh,
        ("file", "shape", "radius", "center", "lower", "upper", "h", "open", "wall", "refine"),
        "[mesh]",
    )
    if ("file" in mesh) == ("shape" in mesh):
        raise CaseError(
            "[mesh]: give exactly one of 'file' (a mesh file) or 'shape' ('disk' or 'rectangle')"
        )
    if "file" in mesh:
        if not isinstance(mesh["file"], str):
            raise CaseError(f"[mesh].file: expected a file name, got {mesh['file']!r}")
        f = Path(mesh["file"])
        f = f if f.is_absolute() else path.parent / f
        if not f.is_file():
            raise CaseError(f"[mesh].file: mesh file not found: {f}")
        for k in ("radius", "center", "lower", "upper", "h"):
            if k in mesh:
                raise CaseError(f"[mesh].{k}: only for built-in shapes, not with 'file'")
    else:
        shape = mesh["shape"]
        if shape not in ("disk", "rectangle"):
            raise CaseError(f"[mesh].shape: expected 'disk' or 'rectangle', got {shape!r}")
        if "h" not in mesh:
            raise CaseError("[mesh].h: missing (required for built-in shapes)")
        _number(mesh["h"], "[mesh].h", positive=True)
        if shape == "disk":
            if "radius" in mesh:
                _number(mesh["radius"], "[mesh].radius", positive=True)
            if "center" in mesh:
                _point(mesh["center"], "[mesh].center")
        else:
            for k in ("lower", "upper"):
                if k not in mesh:
                    raise CaseError(f"[mesh].{k}: missing (required for a rectangle)")
                _point(mesh[k], f"[mesh].{k}")
    for k in ("open", "wall"):
        if k in mesh:
            _boundary(mesh[k], f"[mesh].{k}")
    if "refine" in mesh and (
        not isinstance(mesh["refine"], int)
        or isinstance(mesh["refine"], bool)
        or mesh["refine"] < 0
    ):
        raise CaseError(f"[mesh].refine: expected an integer >= 0, got {mesh['refine']!r}")

    model = raw["model"]
    _keys(
        model, ("type", "k", "support", "solver", "tol", "nu", "lam", "eps_h", "eps_m"), "[model]"
    )
    mtype = model.get("type", "variational")
    if mtype not in ("variational", "bcre"):
        raise CaseError(f"[model].type: expected 'variational' or 'bcre', got {mtype!r}")
    if "k" in model:
        _number(model["k"], "[model].k", positive=True)
    _support(model.get("support", 0.0), mesh)
    if mtype == "variational":
        for k in ("nu", "lam", "eps_h", "eps_m"):
            if k in model:
                raise CaseError(f"[model].{k}: only for type = 'bcre'")
        if "solver" in model and model["solver"] not in SOLVERS:
            raise CaseError(
                f"[model].solver: expected one of {', '.join(SOLVERS)}, got {model['solver']!r}"
            )
        if "tol" in model:
            _number(model["tol"], "[model].tol", positive=True)
    else:
        if "nu" not in model:
            raise CaseError("[model].nu: missing (required for type = 'bcre')")
        _number(model["nu"], "[model].nu", positive=True)
        for k in ("lam", "eps_h", "eps_m"):
            if k in model:
                _number(model[k], f"[model].{k}", nonneg=True)
        for k in ("solver", "tol"):
            if k in model:
                raise CaseError(f"[model].{k}: only for type = 'variational'")

    sources = raw.get("sources", [])
    if not isinstance(sources, list):
        raise CaseError("sources: expected an array of tables ([[sources]])")
    for i, s in enumerate(sources):
        where = f"[[sources]][{i}]"
        if not isinstance(s, dict) or "type" not in s:
            raise CaseError(f"{where}.type: missing (one of {', '.join(_SOURCE_KEYS)})")
        if s["type"] not in _SOURCE_KEYS:
            raise CaseError(
                f"{where}.type: expected one of {', '.join(_SOURCE_KEYS)}, got {s['type']!r}"
            )
        allowed, required = _SOURCE_KEYS[s["type"]]
        _keys(s, allowed, where, required)
        for k in ("rate", "intensity", "speed", "start", "radius"):
            if k in s:
                _number(s[k], f"{where}.{k}", nonneg=True)
        if "radius" in s and s["type"] == "disk":
            _number(s["radius"], f"{where}.radius", positive=True)
        if "stop" in s:
            _number(s["stop"], f"{where}.stop", positive=True)
            if s["stop"] <= s.get("start", 0.0):
                raise CaseError(f"{where}.stop: must be after start")
        if "center" in s:
            _point(s["center"], f"{where}.center")
        if "path" in s:
            if not isinstance(s["path"], list) or len(s["path"]) < 2:
                raise CaseError(f"{where}.path: expected two or more points [[x, y], ...]")
            for j, p in enumerate(s["path"]):
                _point(p, f"{where}.path[{j}]")
        if "mode" in s and s["mode"] not in ("stop", "bounce"):
            raise CaseError(f"{where}.mode: expected 'stop' or 'bounce', got {s['mode']!r}")

    time = raw["time"]
    _keys(time, ("t_end", "dt"), "[time]", required=("t_end",))
    _number(time["t_end"], "[time].t_end", positive=True)
    if "dt" in time:
        _number(time["dt"], "[time].dt", positive=True)
    elif mtype == "variational":
        raise CaseError("[time].dt: missing (required for the variational model)")

    events = raw.get("events", [])
    if not isinstance(events, list):
        raise CaseError("events: expected an array of tables ([[events]])")
    for i, e in enumerate(events):
        where = f"[[events]][{i}]"
        _keys(e, ("time", "k", "open", "wall", "source"), where, required=("time",))
        _number(e["time"], f"{where}.time", positive=True)
        if "k" in e:
            _number(e["k"], f"{where}.k", positive=True)
        for k in ("open", "wall"):
            if k in e:
                _boundary(e[k], f"{where}.{k}")
        if "source" in e and e["source"] != "off":
            raise CaseError(f"{where}.source: the only value is 'off' (all sources stop)")
        if mtype != "variational":
            raise CaseError(f"{where}: events are supported for the variational model only")

    out = raw.get("output", {})
    _keys(out, ("folder", "name", "vtk", "png"), "[output]")
    for k in ("folder", "name"):
        if k in out and not isinstance(out[k], str):
            raise CaseError(f"[output].{k}: expected a string, got {out[k]!r}")
    for k in ("vtk", "png"):
        if k in out and not isinstance(out[k], bool):
            raise CaseError(f"[output].{k}: expected true or false, got {out[k]!r}")
    vary, zipped = sweep_table(raw.get("sweep", {}))
    return Case(
        path=path,
        mesh=mesh,
        model=model,
        sources=sources,
        time=time,
        events=events,
        output=out,
        raw={k: v for k, v in raw.items() if k != "sweep"},
        sweep=vary,
        sweep_zip=zipped,
    )


def sweep_table(table) -> tuple[dict, bool]:
    """The ``[sweep]`` table as ``({key path: [values]}, zip)``.

    Key paths may be quoted (``"sources.0.rate" = [...]``) or dotted TOML keys
    (``model.k = [...]``, read as nested tables); each takes a non-empty list of values.
    The key paths themselves are checked by :func:`femsand.run.sweep.plan_sweep`.
    """
    if not isinstance(table, dict):
        raise CaseError(f"[sweep]: expected a table, got {_type_name(table)}")
    zipped = table.get("zip", False)
    if not isinstance(zipped, bool):
        raise CaseError(f"[sweep].zip: expected true or false, got {zipped!r}")
    vary: dict = {}

    def walk(prefix, t):
        for k, v in t.items():
            key = f"{prefix}.{k}" if prefix else str(k)
            if prefix == "" and k == "zip":
                continue
            if isinstance(v, dict):
                walk(key, v)
            elif isinstance(v, list) and v:
                vary[key] = v
            else:
                raise CaseError(f"[sweep].{key}: expected a non-empty list of values, got {v!r}")

    walk("", table)
    return vary, zipped


def load_case(path: str | Path) -> Case:
    """Read and validate a case file."""
    path = Path(path)
    if not path.is_file():
        raise CaseError(f"case file not found: {path}")
    try:
        raw = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as exc:
        raise CaseError(f"{path}: not valid TOML: {exc}") from exc
    try:
        return validate(raw, path)
    except CaseError as exc:
        raise CaseError(f"{path}: {exc}") from None
