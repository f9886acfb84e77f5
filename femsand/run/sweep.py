"""Parameter sweeps: which runs a sweep makes, checked before any of them starts.

A sweep varies entries of a case file given by *key paths*: ``model.k``,
``time.dt``, ``mesh.refine``, ``sources.0.rate`` (the rate of the first
``[[sources]]`` table), ``events.1.time``, ``model.support.offset``.  Each key path
takes a list of values; the runs are every combination of them (the cartesian
product, the first key varying slowest) or, with ``zip``, the lists taken side by
side.  A sweep can also vary the keyword arguments of a Python function that builds
a model (see :func:`femsand.sweep`); its key paths are then the argument names.

Every key path and every value is checked here, before any run: the value is put
into a copy of the case file, which is validated like a case file on disk
(:func:`femsand.io.case.validate`), so an error names the key path and the value.
"""

from __future__ import annotations

import copy
import functools
import inspect
import itertools
import json
import math
import re
import tomllib
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from femsand.errors import SweepError
from femsand.io.case import Case, CaseError, load_case, validate

__all__ = ["SweepError", "SweepRun", "SweepPlan", "parse_vary", "plan_sweep", "value_text"]

# the tables of a case file whose entries a sweep may vary
_TABLES = ("mesh", "model", "sources", "time", "events", "output")
# arrays of tables: the next component of a key path is an index
_ARRAYS = ("sources", "events")
# set by the sweep itself (each run writes to its own folder)
_OWNED = ("output.folder", "output.name")
_BARE = re.compile(r"^[A-Za-z_][A-Za-z0-9_\-./]*$")


@dataclass(frozen=True)
class SweepRun:
    """One run of a sweep.

    Attributes
    ----------
    index : int
        Position in the sweep (its folder is ``run_<index>``).
    params : dict
        Key path -> value of this run.
    raw : dict or None
        The case file with the values put in (None for a Python function).
    """

    index: int
    params: dict
    raw: dict | None = None

    @property
    def folder(self) -> str:
        return f"run_{self.index:03d}"


@dataclass
class SweepPlan:
    """The runs of a sweep and what builds them.

    Attributes
    ----------
    keys : list of str
        The key paths varied, in order.
    runs : list of SweepRun
    case : Case or callable
        The validated case file, or the function ``case(**params) -> (model, run_kwargs)``.
    zip : bool
        Whether the value lists were paired instead of combined.
    """

    keys: list
    runs: list
    case: Any
    zip: bool = False

    @property
    def name(self) -> str:
        """Name of every run's VTK series (``[output].name`` or the case file's stem)."""
        if isinstance(self.case, Case):
            return self.case.output.get("name", self.case.path.stem)
        return "run"

    def manifest(self) -> dict:
        """What identifies the sweep in its output folder (``sweep.json``)."""
        return {
            "case": _describe(self.case),
            "keys": list(self.keys),
            "zip": self.zip,
            "runs": [json.loads(_json(r.params)) for r in self.runs],
        }


def _describe(case) -> str:
    """The case file's path, or the function's qualified name (and a partial's
    arguments)."""
    if isinstance(case, Case):
        return str(case.path.resolve())
    fn, bound = case, ""
    if isinstance(case, functools.partial):
        fn = case.func
        bound = f" with {_json({'args': list(case.args), 'keywords': case.keywords})}"
    return f"{getattr(fn, '__module__', '?')}.{getattr(fn, '__qualname__', repr(fn))}{bound}"


def _json(v) -> str:
    return json.dumps(v, sort_keys=True, default=repr)


def value_text(v) -> str:
    """A value as it is written in the sweep table (numbers to full precision)."""
    if isinstance(v, float):
        return repr(v)
    if isinstance(v, str | int | bool) or v is None:
        return str(v)
    return _json(v)


# ------------------------------------------------------------------ --vary specs
def _split_top(text: str) -> list[str]:
    """Split at the commas that are not inside brackets, braces or quotes."""
    out: list[str] = []
    cur: list[str] = []
    depth, quote = 0, ""
    for c in text:
        if quote:
            quote = "" if c == quote else quote
        elif c in "\"'":
            quote = c
        elif c in "[{":
            depth += 1
        elif c in "]}":
            depth -= 1
        elif c == "," and depth == 0:
            out.append("".join(cur))
            cur = []
            continue
        cur.append(c)
    out.append("".join(cur))
    return out


def _value(item: str, key: str):
    item = item.strip()
    if not item:
        raise SweepError(f"--vary {key}: an empty value (two commas, or a comma at the end)")
    try:
        return tomllib.loads(f"v = {item}")["v"]
    except tomllib.TOMLDecodeError:
        if _BARE.match(item):  # a bare word: a string (a group name, a solver)
            return item
        raise SweepError(
            f"--vary {key}: cannot read the value {item!r} (a number, true / false, a "
            "word, a quoted string or a TOML list such as [0.5, 0.5])"
        ) from None


def parse_vary(specs: Sequence[str]) -> dict:
    """Read ``KEY=V1,V2,...`` specs into ``{key path: [values]}``.

    Values are TOML values (``0.6``, ``true``, ``"open"``, ``[0.5, 0.5]``) or bare
    words (``open``); commas inside brackets do not split values.

    Raises
    ------
    SweepError
        For a spec without ``=``, an empty key or value, a value that cannot be read,
        or a key given twice.
    """
    if isinstance(specs, str):
        specs = [specs]
    vary: dict = {}
    for spec in specs:
        key, eq, rhs = str(spec).partition("=")
        key = key.strip()
        if not eq or not key:
            raise SweepError(
                f"--vary {spec!r}: expected KEY=VALUE[,VALUE...], e.g. model.k=0.6,0.8"
            )
        if key in vary:
            raise SweepError(f"--vary {key}: given twice")
        vary[key] = [_value(item, key) for item in _split_top(rhs)]
    return vary


# ------------------------------------------------------------------ key paths
def _set(raw: dict, key: str, value) -> None:
    """Put ``value`` at ``key`` in the case dict ``raw`` (tables created as needed)."""
    parts = key.split(".")
    if any(not p for p in parts):
        raise SweepError(f"{key}: not a key path (empty component); e.g. model.k, sources.0.rate")
    if parts[0] not in _TABLES:
        raise SweepError(
            f"{key}: unknown key path: {parts[0]!r} is not a table of a case file "
            f"(one of: {', '.join(_TABLES)})"
        )
    if key in _OWNED:
        raise SweepError(f"{key}: set by the sweep (each run writes to its own folder)")
    if len(parts) == 1:
        raise SweepError(f"{key}: names a whole table; vary one of its keys, e.g. {key}.k")
    node: Any = raw
    for i, p in enumerate(parts[:-1]):
        where = ".".join(parts[: i + 1])
        if isinstance(node, list):
            if not p.isdigit():
                raise SweepError(
                    f"{key}: {where}: expected an index into the [[{parts[0]}]] tables "
                    f"(0 to {len(node) - 1}), got {p!r}"
                )
            if int(p) >= len(node):
                raise SweepError(
                    f"{key}: {where}: the case has {len(node)} [[{parts[0]}]] table(s) "
                    f"(indices 0 to {len(node) - 1})"
                )
            node = node[int(p)]
            continue
        if p not in node:
            node[p] = [] if (i == 0 and p in _ARRAYS) else {}
        node = node[p]
        if i == 0 and p in _ARRAYS and not isinstance(node, list):
            raise SweepError(f"{key}: {p} is not an array of tables")
        if not isinstance(node, dict | list):
            raise SweepError(f"{key}: {where} is a value, not a table")
    last = parts[-1]
    if isinstance(node, list):
        raise SweepError(f"{key}: vary a key of one [[{parts[0]}]] table, e.g. {parts[0]}.0.rate")
    node[last] = value


def _check_case_values(case: Case, vary: dict) -> None:
    """Each value alone, then every run, validated as a case file."""
    for key, values in vary.items():
        for v in values:
            raw = copy.deepcopy(case.raw)
            _set(raw, key, copy.deepcopy(v))
            try:
                validate(raw, case.path)
            except CaseError as exc:
                raise SweepError(f"{key} = {value_text(v)}: {exc}") from None


def _combinations(vary: dict, zipped: bool) -> list[dict]:
    keys = list(vary)
    if zipped:
        n = {len(v) for v in vary.values()}
        if len(n) > 1:
            lens = ", ".join(f"{k}: {len(v)}" for k, v in vary.items())
            raise SweepError(f"zip = true needs value lists of one length, got {lens}")
        return [dict(zip(keys, vals)) for vals in zip(*vary.values())]
    return [dict(zip(keys, vals)) for vals in itertools.product(*vary.values())]


def _check_callable(fn: Callable, vary: dict) -> None:
    try:
        sig = inspect.signature(fn)
    except (TypeError, ValueError):  # a builtin: nothing to check
        return
    if any(p.kind is p.VAR_KEYWORD for p in sig.parameters.values()):
        return
    for key in vary:
        if (
            key not in sig.parameters
            or sig.parameters[key].kind is inspect.Parameter.POSITIONAL_ONLY
        ):
            names = [n for n, p in sig.parameters.items() if p.kind is not p.POSITIONAL_ONLY]
            raise SweepError(
                f"{key}: not an argument of {getattr(fn, '__name__', fn)} "
                f"(its arguments: {', '.join(names) or 'none'})"
            )


def plan_sweep(case, vary=None, *, zip: bool | None = None) -> SweepPlan:
    """Check a sweep and list its runs.

    Parameters
    ----------
    case : str, Path, Case or callable
        A case file (its ``[sweep]`` table is used, ``vary`` adds to it or replaces its
        keys), or a function ``case(**params) -> (model, run_kwargs)``.
    vary : dict or sequence of str, optional
        ``{key path: [values]}`` or ``KEY=V1,V2`` specs (:func:`parse_vary`).
    zip : bool, optional
        Pair the value lists instead of combining them (default: the case file's
        ``[sweep].zip``, else False).

    Raises
    ------
    SweepError
        Naming the key path (and value) that is wrong, before any run.
    """
    if vary is None:
        vary = {}
    elif isinstance(vary, str) or (isinstance(vary, Sequence) and not isinstance(vary, Mapping)):
        vary = parse_vary(vary)
    elif isinstance(vary, Mapping):
        vary = {str(k): v for k, v in vary.items()}
    else:
        raise SweepError(f"vary: expected a dict of key path -> values, got {type(vary).__name__}")
    for key, values in vary.items():
        if isinstance(values, str | bytes) or not isinstance(values, Sequence):
            raise SweepError(f"{key}: expected a list of values, got {values!r}")
        if len(values) == 0:
            raise SweepError(f"{key}: no values")
        for v in values:
            if isinstance(v, float) and not math.isfinite(v):
                raise SweepError(f"{key} = {v!r}: expected a finite value")
        vary[key] = list(values)
    if callable(case) and not isinstance(case, Case):
        if not vary:
            raise SweepError("nothing to vary: give vary={argument: [values]}")
        _check_callable(case, vary)
        combos = _combinations(vary, bool(zip))
        return SweepPlan(
            list(vary), [SweepRun(i, p) for i, p in enumerate(combos)], case, bool(zip)
        )
    if not isinstance(case, Case):
        if not isinstance(case, str | Path):
            raise SweepError(
                f"case: expected a case file or a function returning (model, run_kwargs), "
                f"got {type(case).__name__}"
            )
        case = load_case(case)
    merged = dict(case.sweep)
    merged.update(vary)
    if not merged:
        raise SweepError(f"{case.path}: nothing to vary: give --vary KEY=V1,V2 or a [sweep] table")
    zipped = case.sweep_zip if zip is None else bool(zip)
    _check_case_values(case, merged)
    runs = []
    for i, params in enumerate(_combinations(merged, zipped)):
        raw = copy.deepcopy(case.raw)
        for k, v in params.items():
            _set(raw, k, copy.deepcopy(v))
        try:
            validate(raw, case.path)
        except CaseError as exc:
            what = ", ".join(f"{k} = {value_text(v)}" for k, v in params.items())
            raise SweepError(f"run {i} ({what}): {exc}") from None
        runs.append(SweepRun(i, params, raw))
    return SweepPlan(list(merged), runs, case, zipped)
