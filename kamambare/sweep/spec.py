"""The sweep file: a base scenario, axes over its keys, and how they combine (``kamambare.sweep/1``).

Format (TOML; documented in ``docs/cli.md``)::

    base = ""                  # a scenario file, relative to this file; "" = the packaged default
    combine = "grid"           # every combination of the axes (default), or "zip": the i-th values together
    description = "..."        # optional
    [axes]
    "robot.gear_ratio" = [269.0, 500.0, 719.0]                # a list of values
    "limits.I_max_support_A" = { range = [2.0, 3.5, 4] }       # start, stop, count: evenly spaced
    "motor.J_m" = { logrange = [1e-6, 1e-4, 3] }               # start, stop, count: geometric
    "stages[1].t_f" = [40.0, 60.0]                             # a stage by index (from 0) ...
    'stages["II (l=2)"].t_f' = [40.0, 60.0]                    # ... or by name

An axis key is a path into the *scenario's TOML* (``table.key``, ``list[index]``,
``list["name"]`` for the element of an array of tables whose ``name`` is that string), not a
name from a list kept here: any key the scenario format has, including sections other
engineers add, can be swept.  Each point's scenario is the base's TOML with the axes' values
set, written out again and parsed by :func:`kamambare.gait.scenario.parse_scenario`; so a
key the scenario does not know, a value of the wrong type (``optimizer.N = 12.5``) or out of
range (a negative t_f) is rejected with the scenario's own strictness, before anything is
planned.  A ``range`` of integers whose steps are integers gives integers (for
``optimizer.N``); every other range gives floats.

Every problem raises :class:`~kamambare.errors.ScenarioError` (exit 2) naming the sweep file
and the axis.
"""

from __future__ import annotations

import copy
import hashlib
import itertools
import json
import math
import re
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np
import tomli_w

from ..errors import ScenarioError
from ..gait.scenario import Scenario, default_scenario_text, parse_scenario

SWEEP_KEYS = ("base", "combine", "description", "axes")
COMBINE = ("grid", "zip")

Scalar = float | int | str | bool
Value = Scalar | list


@dataclass(frozen=True)
class Axis:
    """One axis: the key as written in the sweep file, its canonical path in the base scenario
    (``stages[1].t_f`` for ``stages["II (l=2)"].t_f``), its values, and whether it is geometric."""

    key: str
    path: tuple[str | int, ...]
    values: tuple[Value, ...]
    log: bool = False

    @property
    def canonical(self) -> str:
        return format_path(self.path)


@dataclass(frozen=True)
class Point:
    """One design: its number in the sweep's order, the axes' values (by axis key), the whole
    scenario as TOML text, and ``point_id``, a digest of that text (what ``--resume`` matches)."""

    index: int
    params: dict[str, Value]
    scenario_text: str
    point_id: str


@dataclass(frozen=True)
class SweepSpec:
    """A parsed sweep file."""

    source: str
    base: str  # as written; "" = the packaged default scenario
    base_text: str
    combine: Literal["grid", "zip"]
    axes: tuple[Axis, ...]
    description: str = ""

    @property
    def n_points(self) -> int:
        if not self.axes:
            return 1
        if self.combine == "zip":
            return len(self.axes[0].values)
        return math.prod(len(a.values) for a in self.axes)

    def combinations(self) -> list[dict[str, Value]]:
        """The axes' values of every point, in order (a grid varies the last axis fastest)."""
        keys = [a.key for a in self.axes]
        if self.combine == "zip":
            rows = zip(*(a.values for a in self.axes))
        else:
            rows = itertools.product(*(a.values for a in self.axes))
        return [dict(zip(keys, r)) for r in rows]


# --------------------------------------------------------------------------- key paths

_SEGMENT = re.compile(r"""\s*([A-Za-z_][A-Za-z0-9_-]*)((?:\[\s*(?:-?\d+|"[^"]*"|'[^']*'|[^\]"']+)\s*\])*)\s*""")
_INDEX = re.compile(r"""\[\s*(-?\d+|"[^"]*"|'[^']*'|[^\]"']+)\s*\]""")


def parse_key(key: str) -> list[str | int | tuple[str]]:
    """``a.b[2].c`` → ["a", "b", 2, "c"]; a stage by name ``stages["II (l=2)"]`` gives the
    1-tuple ("II (l=2)",) for its index (looked up in the base).  ValueError when malformed."""
    out: list[str | int | tuple[str]] = []
    pos = 0
    while True:
        m = _SEGMENT.match(key, pos)
        if not m or not m.group(1):
            raise ValueError(f"malformed key at {key[pos:]!r}")
        out.append(m.group(1))
        for idx in _INDEX.findall(m.group(2)):
            idx = idx.strip()
            if re.fullmatch(r"-?\d+", idx):
                out.append(int(idx))
            else:
                out.append((idx[1:-1] if idx[:1] in "\"'" else idx,))
        pos = m.end()
        if pos == len(key):
            return out
        if key[pos] != ".":
            raise ValueError(f"malformed key at {key[pos:]!r}")
        pos += 1


def format_path(path: tuple[str | int, ...]) -> str:
    """["stages", 1, "t_f"] → "stages[1].t_f" (the scenario parser's spelling of a key)."""
    s = ""
    for p in path:
        s += f"[{p}]" if isinstance(p, int) else (f".{p}" if s else p)
    return s


def resolve(doc: dict, key: str) -> tuple[str | int, ...]:
    """The canonical path of ``key`` in the TOML document ``doc``: list indices checked and
    names looked up.  A missing *last* table key (or missing tables on the way) is allowed:
    whether the scenario knows it is for the scenario parser to say.  ValueError otherwise."""
    parts = parse_key(key)
    node: Any = doc
    path: list[str | int] = []
    for k, part in enumerate(parts):
        last = k == len(parts) - 1
        if isinstance(part, str):
            if node is not None and not isinstance(node, dict):
                raise ValueError(f"{format_path(tuple(path)) or 'the scenario'} is not a table")
            path.append(part)
            node = None if node is None else node.get(part)
            if last and isinstance(node, (dict, list)) and (isinstance(node, dict) or
                                                            (node and isinstance(node[0], dict))):
                raise ValueError(f"{format_path(tuple(path))} is a table, not a key")
            continue
        if not isinstance(node, list):
            raise ValueError(f"{format_path(tuple(path))} is not an array in the base scenario")
        if isinstance(part, tuple):
            names = [e.get("name") for e in node if isinstance(e, dict)]
            if part[0] not in names:
                raise ValueError(f"no element of {format_path(tuple(path))} is named {part[0]!r} "
                                 f"(names: {names})")
            idx = names.index(part[0])
        else:
            idx = part
            if not -len(node) <= idx < len(node):
                raise ValueError(f"index {idx} is out of range: {format_path(tuple(path))} has "
                                 f"{len(node)} elements")
            idx %= len(node)
        if last:
            raise ValueError(f"{format_path(tuple(path + [idx]))} is an element, not a key")
        path.append(idx)
        node = node[idx]
    return tuple(path)


def set_value(doc: dict, path: tuple[str | int, ...], value: Value) -> None:
    """Set ``doc`` at ``path`` to ``value`` (tables on the way created when missing)."""
    node: Any = doc
    for p in path[:-1]:
        if isinstance(p, int):
            node = node[p]
        else:
            node = node.setdefault(p, {})
    node[path[-1]] = value


# --------------------------------------------------------------------------- values


def _fail(problem: str, source: str, key: str | None = None) -> None:
    raise ScenarioError(problem, file=source, key=key)


def _num(x: Any, what: str, source: str, key: str) -> float | int:
    if isinstance(x, bool) or not isinstance(x, (int, float)) or not math.isfinite(x):
        _fail(f"{what} must be a finite number, got {x!r}", source, key)
    return x


def axis_values(raw: Any, source: str, key: str) -> tuple[tuple[Value, ...], bool]:
    """An axis's values from its TOML: a list, ``{range = [a, b, n]}`` or ``{logrange = [a, b, n]}``."""
    if isinstance(raw, list):
        if not raw:
            _fail("an axis needs at least one value", source, key)
        for v in raw:
            if isinstance(v, dict) or (isinstance(v, float) and not math.isfinite(v)):
                _fail(f"axis values must be finite numbers, strings, booleans or arrays, got {v!r}",
                      source, key)
        return tuple(raw), False
    if not isinstance(raw, dict):
        _fail(f"an axis is a list of values or {{ range = [start, stop, count] }} or "
              f"{{ logrange = [start, stop, count] }}, got {raw!r}", source, key)
    kinds = sorted(raw)
    if kinds not in (["range"], ["logrange"]):
        unknown = [k for k in kinds if k not in ("range", "logrange")]
        _fail(f"unknown key {unknown[0]!r} in the axis (range or logrange)" if unknown
              else "give one of range or logrange, not both", source, key)
    kind = kinds[0]
    spec = raw[kind]
    if not isinstance(spec, list) or len(spec) != 3:
        _fail(f"{kind} must be [start, stop, count], got {spec!r}", source, key)
    a = _num(spec[0], f"{kind} start", source, key)
    b = _num(spec[1], f"{kind} stop", source, key)
    n = spec[2]
    if isinstance(n, bool) or not isinstance(n, int) or n < 1:
        _fail(f"{kind} count must be an integer >= 1, got {n!r}", source, key)
    if n == 1 and a != b:
        _fail(f"{kind} count 1 needs start = stop, got [{a}, {b}, 1]", source, key)
    if kind == "logrange":
        if not (a > 0 and b > 0):
            _fail(f"logrange start and stop must be > 0, got [{a}, {b}, {n}]", source, key)
        vals = np.geomspace(a, b, n) if n > 1 else np.array([float(a)])
        return tuple(float(v) for v in vals), True
    vals = np.linspace(a, b, n)
    if isinstance(a, int) and isinstance(b, int) and (n == 1 or (b - a) % (n - 1) == 0):
        step = 0 if n == 1 else (b - a) // (n - 1)
        return tuple(int(a + k * step) for k in range(n)), False
    return tuple(float(v) for v in vals), False


# --------------------------------------------------------------------------- the file


def _absolute_urdf(doc: dict, base_path: Path | None) -> None:
    """A relative ``robot.urdf`` is relative to the base file: made absolute, so that each
    point's scenario, written elsewhere, names the same URDF."""
    robot = doc.get("robot")
    if base_path is None or not isinstance(robot, dict):
        return
    u = robot.get("urdf")
    if isinstance(u, str) and u and not Path(u).is_absolute():
        robot["urdf"] = str((base_path.parent / u).resolve())


def parse_sweep(text: str, source: str = "<sweep>", base_dir: Path | None = None) -> SweepSpec:
    """Parse and validate a sweep file's ``text`` (``base_dir``: where a relative base is)."""
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"malformed TOML: {exc}", file=source) from None
    unknown = sorted(set(data) - set(SWEEP_KEYS))
    if unknown:
        _fail(f"unknown key {unknown[0]!r} (a sweep file has {list(SWEEP_KEYS)})", source, unknown[0])
    base = data.get("base", "")
    if not isinstance(base, str):
        _fail(f"must be a string (a scenario file, or \"\" for the default), got {base!r}", source, "base")
    combine = data.get("combine", "grid")
    if combine not in COMBINE:
        _fail(f"must be one of {list(COMBINE)}, got {combine!r}", source, "combine")
    description = data.get("description", "")
    if not isinstance(description, str):
        _fail("must be a string", source, "description")
    raw_axes = data.get("axes", {})
    if not isinstance(raw_axes, dict):
        _fail("must be a table of axes", source, "axes")

    base_path: Path | None = None
    if base:
        base_path = Path(base) if Path(base).is_absolute() else (base_dir or Path.cwd()) / base
        try:
            base_text = base_path.read_text(encoding="utf-8")
        except OSError as exc:
            raise ScenarioError(f"base scenario {base_path}: {exc.strerror or exc}", file=source,
                                key="base") from None
        parse_scenario(base_text, str(base_path))  # the base itself is valid
    else:
        base_text = default_scenario_text()
    base_doc = tomllib.loads(base_text)
    _absolute_urdf(base_doc, base_path)

    axes = []
    seen: dict[str, str] = {}
    for key, raw in raw_axes.items():
        values, log = axis_values(raw, source, key)
        try:
            path = resolve(base_doc, key)
        except ValueError as exc:
            raise ScenarioError(f"axis names no scenario key: {exc}", file=source, key=key) from None
        canon = format_path(path)
        if canon in seen:
            _fail(f"the same scenario key {canon} as axis {seen[canon]!r}", source, key)
        seen[canon] = key
        axes.append(Axis(key=key, path=path, values=values, log=log))
    if combine == "zip" and axes:
        n = len(axes[0].values)
        for a in axes[1:]:
            if len(a.values) != n:
                _fail(f"zip needs axes of equal length: {len(a.values)} values here, "
                      f"{n} in {axes[0].key!r}", source, a.key)
    return SweepSpec(source=source, base=base, base_text=tomli_w.dumps(base_doc), combine=combine,
                     axes=tuple(axes), description=description)


def load_sweep(path: str | Path) -> SweepSpec:
    """Read and validate the sweep file at ``path``."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ScenarioError("sweep file not found", file=str(p)) from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ScenarioError(f"cannot read: {getattr(exc, 'strerror', None) or exc}", file=str(p)) from None
    return parse_sweep(text, str(p), p.resolve().parent)


def point_id(scenario_text: str) -> str:
    """A point's identity: the first 16 hex digits of the SHA-256 of its scenario text."""
    return hashlib.sha256(scenario_text.encode("utf-8")).hexdigest()[:16]


def expand(spec: SweepSpec) -> list[tuple[Point, Scenario]]:
    """Every point of the sweep with its parsed scenario.  The first point the scenario parser
    refuses raises a ScenarioError naming the sweep file, the axis (when the parser's key is an
    axis's) and the point's values."""
    base_doc = tomllib.loads(spec.base_text)
    by_path = {a.canonical: a for a in spec.axes}
    out = []
    for i, params in enumerate(spec.combinations()):
        doc = copy.deepcopy(base_doc)
        for a in spec.axes:
            set_value(doc, a.path, params[a.key])
        text = tomli_w.dumps(doc)
        try:
            scenario = parse_scenario(text, f"{spec.source} point {i}")
        except ScenarioError as exc:
            where = str(exc.context.get("key", ""))
            # the parser's key is the axis's, inside it (a vector's element), or a table around it
            axis = by_path.get(where) or next(
                (a for c, a in by_path.items() if where and (where.startswith(c) or c.startswith(where + ".")
                                                             or c.startswith(where + "["))), None)
            values = ", ".join(f"{k} = {json.dumps(v)}" for k, v in params.items())
            raise ScenarioError(
                f"point {i} ({values}): the scenario parser refuses it: "
                f"{f'key {where}: ' if where else ''}{exc.message}",
                file=spec.source, key=axis.key if axis else None) from None
        out.append((Point(index=i, params=params, scenario_text=text, point_id=point_id(text)), scenario))
    return out
