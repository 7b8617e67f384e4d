"""Nonlinear path constraints of a stage problem, g(θ_j) ≥ lower_j at the samples t_1..t_N, as a
self-contained row block of both coupled SQPs (banded :mod:`kamambare.optimise.banded_sqp` and
dense :mod:`kamambare.optimise.coupled`).

A path constraint (``StageProblem.path_constraints``) depends on the joint angles θ_j of one
sample only, through some of the problem's joints (``columns``); it gives g (N,), ∂g/∂θ (N, k)
and ∂²g/∂θ² (N, k, k) (the clearance of a swinging gripper above the surface,
:class:`kamambare.mechanics.clearance.ClearancePath`, is the one the planner uses).  Samples with
lower = −inf have no row.  In the SQP subproblem the linearised rows

    lower_j − g_j ≤ ∂g_j/∂θ · dθ_j ≤ +∞

join the inequality rows, and with their multipliers μ (ProxSuite's / PIQP's sign: μ ≤ 0 on an
active lower bound; the Lagrangian is f + μᵀ g) the Hessian of the Lagrangian gains
Σ_j μ_j ∇²g_j in the θ_j block: the exact second-order term, so the SQP keeps its local
convergence when a clearance row is active.
"""

from __future__ import annotations

from typing import Protocol, Sequence

import numpy as np

from ..errors import InputError


class PathConstraint(Protocol):
    name: str
    columns: tuple[int, ...]
    lower: np.ndarray  # (N,) [the constraint's unit]; −inf: no row at that sample

    def values(self, theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]: ...

    def hessians(self, theta: np.ndarray) -> np.ndarray: ...

    def describe(self) -> dict: ...


class PathRows:
    """The row block of a problem's path constraints over θ (N, n) (all of the problem's joints).

    ``rows``: per constraint the samples (0-based, j − 1) that carry a row; the rows are stacked
    constraint by constraint, sample-ordered within one."""

    def __init__(self, constraints: Sequence[PathConstraint], N: int, n: int, stage: str = "") -> None:
        self.constraints = tuple(constraints)
        self.N, self.n = N, n
        self.rows = []
        for c in self.constraints:
            if np.shape(c.lower) != (N,):
                raise InputError(f"path constraint {c.name!r} has {np.shape(c.lower)} lower bounds for N = {N}",
                                 stage=stage)
            if any(not 0 <= k < n for k in c.columns):
                raise InputError(f"path constraint {c.name!r} names joints {c.columns} of {n}", stage=stage)
            self.rows.append(np.flatnonzero(np.isfinite(c.lower)))
        self.size = int(sum(r.size for r in self.rows))

    def __bool__(self) -> bool:
        return self.size > 0

    def evaluate(self, TH: np.ndarray) -> list[tuple[np.ndarray, np.ndarray]]:
        """[(g (N,), ∂g/∂θ_columns (N, k))] at the angles TH (N, n) of t_1..t_N."""
        return [c.values(TH[:, list(c.columns)]) for c in self.constraints]

    def violation(self, vals) -> float:  # type: ignore[no-untyped-def]
        """ℓ1 violation Σ max(lower − g, 0) [the constraints' units]."""
        return float(sum(np.maximum(c.lower[r] - g[r], 0.0).sum()
                         for c, r, (g, _) in zip(self.constraints, self.rows, vals)))

    def violation_max(self, vals) -> float:  # type: ignore[no-untyped-def]
        """ℓ∞ violation max(lower − g, 0) over the rows [their units] (0 without rows): the SQPs'
        feasibility measure of these rows, beside :meth:`violation`, their merit's."""
        sl = self.slack(vals)
        return float(np.maximum(-sl, 0.0).max()) if sl.size else 0.0

    def slack(self, vals) -> np.ndarray:  # type: ignore[no-untyped-def]
        """(size,) g − lower on the rows."""
        if not self:
            return np.zeros(0)
        return np.concatenate([g[r] - c.lower[r] for c, r, (g, _) in zip(self.constraints, self.rows, vals)])

    def jacobian_theta(self, vals) -> np.ndarray:  # type: ignore[no-untyped-def]
        """(size, n) ∂(row)/∂θ_j of each row's own sample (zero in the columns it does not use)."""
        out = np.zeros((self.size, self.n))
        k = 0
        for c, r, (_, J) in zip(self.constraints, self.rows, vals):
            out[k:k + r.size][:, list(c.columns)] = J[r]
            k += r.size
        return out

    def sample_of_row(self) -> np.ndarray:
        """(size,) the 0-based sample of every row."""
        return np.concatenate(self.rows) if self else np.zeros(0, int)

    def curvature(self, TH: np.ndarray, mu: np.ndarray) -> np.ndarray:
        """(N, n, n) Σ_rows μ ∇²g in θ per sample (zero where no row has a multiplier)."""
        out = np.zeros((self.N, self.n, self.n))
        k = 0
        for c, r in zip(self.constraints, self.rows):
            m = mu[k:k + r.size]
            k += r.size
            on = r[m != 0.0]
            if on.size == 0:
                continue
            cols = list(c.columns)
            H = c.hessians(TH[on][:, cols])  # (|on|, k, k)
            out[np.ix_(on, cols, cols)] += m[m != 0.0][:, None, None] * H
        return out

    def describe(self) -> list[dict]:
        return [c.describe() for c in self.constraints]
