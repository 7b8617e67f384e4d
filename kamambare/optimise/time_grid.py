"""A stage's time grid: uniform (the thesis's Δt = t_f / N) or graded in pieces.

A graded grid is given as pieces (scenario key ``grid``, per stage or in ``[optimizer]``)::

    grid = [[0.85, 0.5], [0.15, 0.5]]     # [time fraction of t_f, share of the N intervals], ...

Piece p spans the time fraction L_p of t_f and holds the share s_p of the intervals
(Σ L_p = 1, Σ s_p = 1): the nodes are t_j = t_f g(j / N) with g the piecewise-linear map of
[0, 1] onto [0, 1] whose breakpoints are (Σ_{q≤p} s_q, Σ_{q≤p} L_q).  Inside a piece the
intervals are equal, Δt = L_p t_f / (s_p N); the example puts half the intervals in the last
15 % of t_f (a density 5.7 times the first 85 %'s).  Why this form: the nodes of N/2 are every
other node of N (g(2j / N)), so the grid check's N/2 plan (``grid_reference = "half"``) merges
adjacent pairs, and the 2N grid splits every interval of N in two wherever the breakpoints
s_p lie on the N grid (they must lie on a node of the N/2 grid: :meth:`TimeGrid.check`), so
"doubling N" keeps its meaning and the N/2 / 2N checks stay comparable.

``grid = "adaptive"`` (:class:`AdaptiveGrid`) is not a grid but a request: the planner derives a
graded grid of this form per stage (:func:`kamambare.gait.grid.adaptive_grid`) before planning it.

The uniform grid (no pieces) keeps every computation as it was: ``StageProblem.dt`` is the
scalar t_f / N and the cost carries no weights, so its results are those of the code before
this module to the last bit.  For a graded grid ``dt`` raises (a scalar Δt would be wrong) and
the users of the grid take ``dts`` (N,) [s] and ``weights`` = Δt_j / (t_f / N) (mean 1).
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np

from ..errors import InputError


@dataclass(frozen=True)
class TimeGrid:
    """The pieces ((time fraction, interval share), ...) of a graded grid; () is uniform."""

    pieces: tuple[tuple[float, float], ...] = ()

    @property
    def uniform(self) -> bool:
        return not self.pieces

    @classmethod
    def parse(cls, value: object, key: str = "grid") -> TimeGrid:
        """From the scenario's value: "uniform", [] or a list of [time fraction, share] pairs."""
        if value is None or value == "uniform" or (isinstance(value, (list, tuple)) and len(value) == 0):
            return cls()
        if not isinstance(value, (list, tuple)) or not all(
                isinstance(p, (list, tuple)) and len(p) == 2 for p in value):
            raise InputError(f"{key} must be \"uniform\", \"adaptive\" or a list of [time fraction, interval share] "
                             f"pairs, got {value!r}", key=key)
        pieces = []
        for p in value:
            try:
                L, s = float(p[0]), float(p[1])
            except (TypeError, ValueError):
                raise InputError(f"{key}: piece {p!r} is not two numbers", key=key) from None
            if not (np.isfinite(L) and np.isfinite(s) and L > 0 and s > 0):
                raise InputError(f"{key}: piece {p!r} needs a positive time fraction and share", key=key)
            pieces.append((L, s))
        for label, k in (("time fractions", 0), ("interval shares", 1)):
            tot = sum(p[k] for p in pieces)
            if abs(tot - 1.0) > 1e-9:
                raise InputError(f"{key}: the {label} sum to {tot:.12g}, not 1", key=key)
        return cls(tuple(pieces))

    def to_list(self) -> list[list[float]] | str:
        return "uniform" if self.uniform else [[L, s] for L, s in self.pieces]

    def nodes_fraction(self, N: int) -> np.ndarray:
        """t_j / t_f at j = 0..N (exactly 0 and 1 at the ends, exact at every piece boundary)."""
        if self.uniform:
            return np.arange(N + 1) / N
        s_b = np.concatenate([[0.0], np.cumsum([p[1] for p in self.pieces])])
        t_b = np.concatenate([[0.0], np.cumsum([p[0] for p in self.pieces])])
        s_b[-1] = t_b[-1] = 1.0
        return np.interp(np.arange(N + 1) / N, s_b, t_b)

    def boundaries(self, N: int) -> list[int]:
        """The node index of every piece boundary, 0 and N included."""
        out = [0]
        s = 0.0
        for _, share in self.pieces[:-1]:
            s += share
            out.append(round(s * N))
        out.append(N)
        return out

    def check(self, N: int, stage: str | None = None, key: str = "grid") -> None:
        """Every piece boundary on a node of this N's grid and every piece with an interval.  The
        grid check's N/2 plan calls it at N/2: a boundary on a node of N/2 is what makes N/2's
        intervals pairs of N's (and N's the halves of N/2's)."""
        if self.uniform:
            return
        s = 0.0
        for _, share in self.pieces[:-1]:
            s += share
            k = s * N
            if abs(k - round(k)) > 1e-6:
                raise InputError(f"{key}: a piece boundary at interval share {s:.6g} is not a node of the "
                                 f"N = {N} grid; choose shares that are multiples of 1/N (of 2/N for the "
                                 "grid check's N/2 plan)", stage=stage, key=key)
        b = self.boundaries(N)
        if any(b1 <= b0 for b0, b1 in itertools.pairwise(b)):
            raise InputError(f"{key}: a piece has no interval at N = {N}", stage=stage, key=key)

    def dts(self, t_f: float, N: int) -> np.ndarray:
        """Δt_j [s], j = 1..N; inside a piece all equal, L_p t_f / n_p."""
        if self.uniform:
            return np.full(N, t_f / N)
        self.check(N)
        out = np.empty(N)
        b = self.boundaries(N)
        for (L, _), j0, j1 in zip(self.pieces, b[:-1], b[1:]):
            out[j0:j1] = L * t_f / (j1 - j0)
        return out

    def times(self, t_f: float, N: int) -> np.ndarray:
        """t_0..t_N [s]: the cumulative sum of :meth:`dts` (t_N = t_f to round-off)."""
        if self.uniform:
            return np.linspace(0.0, t_f, N + 1)
        return np.concatenate([[0.0], np.cumsum(self.dts(t_f, N))])


UNIFORM = TimeGrid()


@dataclass(frozen=True)
class AdaptiveGrid:
    """``grid = "adaptive"``: the planner derives the stage's graded grid from plans of the stage
    itself (:func:`kamambare.gait.grid.adaptive_grid`: locate the dash's onset, put half of N in a
    window around it) and plans N/2 and N on that one fixed grid.  It is no grid by itself: every
    use of it as one (``uniform``, ``dts``, ...) is an InputError, so nothing plans on it unresolved."""

    def to_list(self) -> str:
        return "adaptive"

    def _unresolved(self) -> InputError:
        return InputError("grid = \"adaptive\" is derived by the planner (kamambare plan: "
                          "kamambare.gait.grid.adaptive_grid); this path plans a stage on its grid directly, "
                          "so give the stage a graded grid or \"uniform\"", key="grid")

    @property
    def uniform(self) -> bool:
        raise self._unresolved()

    @property
    def pieces(self) -> tuple:
        raise self._unresolved()

    def check(self, N: int, stage: str | None = None, key: str = "grid") -> None:
        raise self._unresolved()

    def dts(self, t_f: float, N: int) -> np.ndarray:
        raise self._unresolved()

    def times(self, t_f: float, N: int) -> np.ndarray:
        raise self._unresolved()

    def nodes_fraction(self, N: int) -> np.ndarray:
        raise self._unresolved()


ADAPTIVE = AdaptiveGrid()
#: the smallest N of an adaptive stage: its window is placed by plans at N/2, whose window holds N/4
#: intervals (at least 4) between two outer pieces of N/8 each
ADAPTIVE_MIN_N = 16


def check_stage_grid(grid: TimeGrid | AdaptiveGrid, N: int, reference: str | None = None,
                     stage: str | None = None, key: str = "grid", N_key: str | None = None) -> None:
    """A stage's grid against its N, before anything is planned: the N/2 check (``reference``
    "half") needs an even N >= 4 (InputError naming ``N_key``, where the stage's N is set);
    ``grid = "adaptive"`` needs an even N >= :data:`ADAPTIVE_MIN_N` (it is placed by plans at N/2:
    :func:`kamambare.gait.grid.adaptive_grid`); a graded grid passes :meth:`TimeGrid.check` at N and
    at the grid check's second plan's N ("half": N/2, "double": 2N, None: no grid check), else that
    check would fail after the N plan.  InputError naming ``key`` (and the stage, in the adaptive
    message)."""
    where = "" if stage is None else f" (stage {stage!r})"
    if isinstance(grid, AdaptiveGrid):
        if N % 2 or N < ADAPTIVE_MIN_N:
            raise InputError(f"grid = \"adaptive\" plans the stage at N/2 to place its window: it needs an even "
                             f"N >= {ADAPTIVE_MIN_N}, got N = {N}{where}",
                             key=key)
        return
    if reference == "half" and (N % 2 or N < 4):
        raise InputError(f"grid_reference = \"half\" needs an even N >= 4, got N = {N}{where}", key=N_key or key)
    if grid.uniform:
        return
    for n in [N] + {"half": [N // 2], "double": [2 * N]}.get(reference or "", []):
        grid.check(n, stage=stage, key=key)


def parse_grid(value: object, key: str = "grid") -> TimeGrid | AdaptiveGrid:
    """A scenario's ``grid``: "adaptive" (:class:`AdaptiveGrid`), else :meth:`TimeGrid.parse`, which
    parses every other spelling ("uniform", [], pieces) and refuses any other value, strings included."""
    return ADAPTIVE if value == "adaptive" else TimeGrid.parse(value, key=key)


def times_of(t_f: float, N: int, dts: object = None) -> np.ndarray:
    """t_0..t_N [s] from a results.json stage: its ``dts`` when written, else the uniform grid."""
    if dts is None:
        return np.linspace(0.0, float(t_f), int(N) + 1)
    d = np.asarray(dts, float)
    if d.shape != (int(N),):
        raise InputError(f"dts has {d.size} entries, N = {N}")
    return np.concatenate([[0.0], np.cumsum(d)])
