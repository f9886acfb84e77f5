"""The record of a run: per time level and per accepted step, and totals over attempts.

Every model records the same core columns (time, volume, stored volume, inflow,
outflow, outflow per open boundary part) and per-step counts (step size, solver
iterations, linear solves, wall time, error estimate); a model adds its own per-level
diagnostics (``max_slope_ratio``, ``rolling_volume``, ...) through its ``record``.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from femsand.analysis import diagnostics

__all__ = ["History"]

#: Per-step columns and their dtypes.
STEP_COLUMNS = {
    "step_sizes": float,
    "iterations": int,
    "linear_solves": int,
    "step_seconds": float,
    "error_estimates": float,
}
#: Totals over every attempt, rejected ones included.
TOTALS = ("rejected", "total_iterations", "total_linear_solves", "total_factorizations")


class History:
    """Columns that grow by one entry per time level (``levels``) or per accepted step
    (``steps``), plus totals over all attempts.

    Parameters
    ----------
    parts : list of str
        Names of the open boundary parts whose outflow is recorded separately.
    """

    def __init__(self, parts: list[str]):
        self.parts = list(parts)
        self.levels: dict[str, list[float]] = {"times": [], "inflow": [], "outflow": []}
        self.by_part: dict[str, list[float]] = {p: [] for p in self.parts}
        self.steps: dict[str, list] = {k: [] for k in STEP_COLUMNS}
        self.totals = dict.fromkeys(TOTALS, 0)

    # -- recording ---------------------------------------------------------------------
    def start(self, t: float, record: dict[str, float]) -> None:
        """The first time level (nothing has flowed yet)."""
        self._level(t, 0.0, {p: 0.0 for p in self.parts}, record)

    def attempt(self, outcome) -> None:
        """Count the work of a step attempt, accepted or not."""
        self.totals["total_iterations"] += outcome.iterations
        self.totals["total_linear_solves"] += outcome.linear_solves
        self.totals["total_factorizations"] += outcome.factorizations

    def reject(self) -> None:
        self.totals["rejected"] += 1

    def accept(
        self,
        t: float,
        tau: float,
        outcome,
        part_weights: dict,
        seconds: float,
        record: dict[str, float],
    ) -> None:
        """Record an accepted step ending at ``t`` and the time level it reached."""
        out = outcome.outflow
        by_part = {p: self.by_part[p][-1] for p in self.parts}
        for name, w in part_weights.items():
            by_part[name] += float(w @ out)
        self._level(t, outcome.inflow, by_part, record, outflow=float(out.sum()))
        for key, value in (
            ("step_sizes", tau),
            ("iterations", outcome.iterations),
            ("linear_solves", outcome.linear_solves),
            ("step_seconds", seconds),
            ("error_estimates", outcome.error),
            *outcome.record.items(),
        ):
            self.steps.setdefault(key, []).append(value)

    def _level(self, t, inflow, by_part, record, outflow: float = 0.0) -> None:
        lv = self.levels
        first = not lv["times"]
        lv["times"].append(float(t))
        lv["inflow"].append(inflow if first else lv["inflow"][-1] + inflow)
        lv["outflow"].append(outflow if first else lv["outflow"][-1] + outflow)
        for p in self.parts:
            self.by_part[p].append(by_part[p])
        for key, value in record.items():
            lv.setdefault(key, []).append(float(value))

    # -- reading -----------------------------------------------------------------------
    @property
    def accepted(self) -> int:
        return len(self.steps["step_sizes"])

    @property
    def t(self) -> float:
        return self.levels["times"][-1]

    def balance(self) -> float:
        """Relative mass-balance error at the last time level."""
        lv = self.levels
        return float(
            diagnostics.balance_error(lv["stored_volume"][-1], lv["inflow"][-1], lv["outflow"][-1])
        )

    def arrays(self) -> dict[str, Any]:
        """Every column as an array: time levels, per-step columns, outflow per part."""
        out: dict[str, Any] = {k: np.asarray(v, dtype=float) for k, v in self.levels.items()}
        out.update(
            {k: np.asarray(v, dtype=STEP_COLUMNS.get(k, float)) for k, v in self.steps.items()}
        )
        out["outflow_by_part"] = {p: np.asarray(v, dtype=float) for p, v in self.by_part.items()}
        out.update(self.totals, accepted=self.accepted)
        return out

    def table(self, extra: tuple[str, ...] = ()) -> dict[str, np.ndarray]:
        """Columns of the history CSV: time, volume, the model's ``extra`` columns,
        inflow, outflow, outflow per part and the balance error."""
        lv = {k: np.asarray(v, dtype=float) for k, v in self.levels.items()}
        cols = {"time": lv["times"], "volume": lv["volume"]}
        cols.update({k: lv[k] for k in extra})
        cols.update(inflow=lv["inflow"], outflow=lv["outflow"])
        for p in self.parts:
            cols[f"outflow:{p}"] = np.asarray(self.by_part[p], dtype=float)
        cols["balance_error"] = diagnostics.balance_error(
            lv["stored_volume"], lv["inflow"], lv["outflow"]
        )
        return cols

    # -- checkpoints -------------------------------------------------------------------
    def to_arrays(self) -> dict[str, np.ndarray]:
        """Everything, as flat arrays for a checkpoint."""
        d = {f"level:{k}": np.asarray(v, dtype=float) for k, v in self.levels.items()}
        d.update(
            {
                f"step:{k}": np.asarray(v, dtype=STEP_COLUMNS.get(k, float))
                for k, v in self.steps.items()
            }
        )
        d["part_names"] = np.array(self.parts, dtype=str)
        d["part_outflow"] = np.array([self.by_part[p] for p in self.parts], dtype=float).reshape(
            len(self.parts), -1
        )
        d["totals"] = np.array([self.totals[k] for k in TOTALS], dtype=np.int64)
        return d

    @classmethod
    def from_arrays(cls, d: dict) -> History:
        h = cls([str(p) for p in d["part_names"]])
        h.levels = {k[6:]: v.tolist() for k, v in d.items() if k.startswith("level:")}
        h.steps = {k[5:]: v.tolist() for k, v in d.items() if k.startswith("step:")}
        h.by_part = {p: d["part_outflow"][i].tolist() for i, p in enumerate(h.parts)}
        h.totals = {k: int(v) for k, v in zip(TOTALS, d["totals"])}
        return h
