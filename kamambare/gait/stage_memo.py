"""A stage's plan reused by the scenarios that pose the same stage problem (a design sweep's points).

:func:`kamambare.gait.planner.plan_cycle` computes every stage's start state from the targets
before anything is optimised and then plans each stage on its own, deterministically: a stage's
:class:`~kamambare.optimise.stage_result.StageResult` (or the project error it raises) is a
function of what its plan reads — the scenario (``ctx`` is built from it alone), the stage and its
start state.  Two scenarios that differ only in *another* stage's own keys (``stages["X"].t_f``
for X not this stage) pose this stage the same problem, and :class:`StageMemo` plans it once.

The key (:func:`stage_key`) is the SHA-256 of an exact encoding (:func:`canonical`: every field of
every dataclass by name, floats by their hex digits, arrays by dtype, shape and bytes; any other
type is a TypeError, never a guess) of

* the whole parsed :class:`~kamambare.gait.scenario.Scenario` — every section, the defaults
  included — with two fields left out: ``stages``, of which only this stage's own spec(s) are in
  (the two of a concurrent pair), and ``source``, the file name, which no stage's plan reads
  (messages of a stage's errors name the stage, never the file: ``_plan_stage``'s ``within``);
* the stage object itself (its type and its spec(s)), its position in the walk and the walk's length;
* its start state: q's bytes, the gripping legs and t.

What is *not* in it, and why that is sound: the other stages' specs.  No code that plans a stage
reads ``scenario.stages`` (only :func:`~kamambare.gait.planner.build_walk` does, to build the
walk); what the predecessors fix of this stage — where it starts — is its start state, in the
key byte for byte.  A later stage cannot change this one's plan (each is planned from its own
start) — but for twins (:mod:`kamambare.gait.twin`): a twin is planned from its leader's solves,
so the memo's unit is a group of :func:`~kamambare.gait.planner.twin_groups` (a leader and its
twins, or one stage alone), keyed by its stages' keys in order (:func:`group_key`).  ``tests/gait/test_stage_memo.py`` checks the claim: every leaf field of the scenario,
changed, changes every stage's key; a stage's own key changes only its key and the keys of the
stages whose start it moves.

What is stored: the pickled [(k, result, end state), ...] of a planned group, or the pickled project
error (:class:`~kamambare.errors.KamambareError`: InfeasibleError, NotConvergedError,
InputError) it raised — as deterministic as a result.  Any other exception (a point's time
limit, a bug) is not stored and passes through.  A hit is unpickled afresh: the caller gets its
own objects, equal bit for bit to the stored ones, and may change them (``plan_cycle`` sets the
end states' t).  A reused stage's ``t_proc_s`` (and its other timings) are those of the plan it
was taken from.
"""

from __future__ import annotations

import dataclasses
import hashlib
import math
import pickle
import struct
from pathlib import PurePath
from typing import Any, Callable, Iterable

import numpy as np

from ..errors import KamambareError

# --------------------------------------------------------------------------- the encoding


def _put(obj: Any, out: list[bytes]) -> None:
    """Append the exact encoding of ``obj`` to ``out`` (type-tagged, length-prefixed)."""
    if obj is None:
        out.append(b"N")
    elif isinstance(obj, bool):  # (before int: a bool is an int)
        out.append(b"T" if obj else b"F")
    elif isinstance(obj, int):
        out.append(b"i%d;" % obj)
    elif isinstance(obj, float):
        # hex: every float exactly, -0.0 apart from 0.0 (NaN never reaches a parsed scenario)
        out.append(b"f" + (obj.hex() if not math.isnan(obj) else "nan").encode() + b";")
    elif isinstance(obj, str):
        b = obj.encode("utf-8")
        out.append(b"s%d:" % len(b) + b)
    elif isinstance(obj, bytes):
        out.append(b"b%d:" % len(obj) + obj)
    elif isinstance(obj, PurePath):
        _put(str(obj), out)
        out[-1] = b"p" + out[-1]
    elif isinstance(obj, np.ndarray):
        a = np.ascontiguousarray(obj)
        out.append(b"a" + a.dtype.str.encode() + struct.pack("<q", a.ndim)
                   + struct.pack(f"<{a.ndim}q", *a.shape) + a.tobytes())
    elif isinstance(obj, np.generic):
        _put(np.asarray(obj), out)
    elif dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        # the fields that make its value (compare=False marks a cache: a stage's ``_geometry``, what
        # end_state computed from the spec and a start q, which are in the key themselves)
        _put_fields(obj, ((f.name, getattr(obj, f.name)) for f in dataclasses.fields(obj) if f.compare), out)
    elif isinstance(obj, (tuple, list)):
        out.append(b"(" if isinstance(obj, tuple) else b"[")
        out.append(struct.pack("<q", len(obj)))
        for x in obj:
            _put(x, out)
        out.append(b")")
    elif isinstance(obj, dict):
        items = sorted((canonical(k), v) for k, v in obj.items())
        out.append(b"{" + struct.pack("<q", len(items)))
        for k, v in items:
            out.append(k)
            _put(v, out)
        out.append(b"}")
    elif isinstance(obj, (set, frozenset)):
        out.append(b"<" + struct.pack("<q", len(obj)) + b"".join(sorted(canonical(x) for x in obj)) + b">")
    else:  # an unknown type is refused rather than encoded by a guess (repr can truncate, id can repeat)
        raise TypeError(f"stage_memo: no exact encoding of {type(obj).__qualname__}")


def _put_fields(obj: Any, fields: Iterable[tuple[str, Any]], out: list[bytes]) -> None:
    out.append(b"D" + f"{type(obj).__module__}.{type(obj).__qualname__}".encode() + b":")
    for name, value in fields:
        _put(name, out)
        _put(value, out)
    out.append(b"/D")


def canonical(obj: Any) -> bytes:
    """The exact encoding of ``obj``: equal bytes for equal values, of dataclasses (every field),
    tuples, lists, dicts, sets, str, int, float, bool, None, paths and numpy arrays."""
    out: list[bytes] = []
    _put(obj, out)
    return b"".join(out)


# --------------------------------------------------------------------------- the key


def own_specs(stage: Any) -> tuple[Any, ...]:
    """The scenario's stage specs that a walk stage plans: its ``spec``, or a concurrent pair's two."""
    if hasattr(stage, "first") and hasattr(stage, "second"):  # PairSwingStage
        return (stage.first, stage.second)
    return (stage.spec,)


def group_key(scenario: Any, stages: list, starts: list, group: list[int]) -> bytes:
    """The key of a group of :func:`kamambare.gait.planner.twin_groups` (a leader and its twins, or
    one stage): the SHA-256 of its stages' :func:`stage_key` s in the group's order.  A twin is
    planned from its leader's solves, so its plan reads the leader's problem too: the group, not the
    stage, is the unit (a stage that is a twin in one point and alone in another has two keys)."""
    n = len(stages)
    h = hashlib.sha256(b"kamambare.stage_memo.group/1" + struct.pack("<q", len(group)))
    for k in group:
        h.update(stage_key(scenario, k, n, stages[k], starts[k]))
    return h.digest()


def stage_key(scenario: Any, k: int, n: int, stage: Any, start: Any) -> bytes:
    """The memo's key of walk stage ``k`` of ``n`` (``stage``, from ``start``) in ``scenario``:
    the SHA-256 of the scenario's every field but ``source``, with ``stages`` reduced to this
    stage's own spec(s), the stage object, k, n and the start state (see the module docstring)."""
    out: list[bytes] = [b"kamambare.stage_memo/1"]
    fields = [(f.name, getattr(scenario, f.name)) for f in dataclasses.fields(scenario) if f.name != "source"]
    fields = [(name, own_specs(stage) if name == "stages" else value) for name, value in fields]
    _put_fields(scenario, fields, out)
    _put(stage, out)
    _put((k, n), out)
    _put(start, out)  # GaitState: q (bytes), gripping, t
    return hashlib.sha256(b"".join(out)).digest()


# --------------------------------------------------------------------------- the memo


class StageMemo:
    """Planned stage groups by :func:`group_key`, pickled: their results or the project error raised.

    ``hits`` counts the stages taken from the memo (a group's ``names``), ``planned`` the groups
    planned and stored; ``hit_names`` the names of the stages taken since the last :meth:`take_hits`."""

    def __init__(self) -> None:
        self._store: dict[bytes, tuple[bool, bytes]] = {}
        self.hits = 0
        self.planned = 0
        self.hit_names: list[str] = []

    def __len__(self) -> int:
        return len(self._store)

    def take_hits(self) -> list[str]:
        """The names of the stages reused since the last call (and forget them)."""
        names, self.hit_names = self.hit_names, []
        return names

    def plan(self, key: bytes, names: list[str], plan: Callable[[], Any]) -> Any:
        """``plan()``'s value for ``key``: from the memo (a fresh unpickled copy; a stored error
        raised again), else planned now and stored with its project error if it raises one."""
        hit = self._store.get(key)
        if hit is not None:
            self.hits += len(names)
            self.hit_names.extend(names)
            ok, blob = hit
            value = pickle.loads(blob)
            if ok:
                return value
            raise value
        try:
            value = plan()
        except KamambareError as exc:  # (deterministic, as a result is; a time limit or a bug is not stored)
            self._store[key] = (False, pickle.dumps(exc, protocol=pickle.HIGHEST_PROTOCOL))
            self.planned += 1
            raise
        # stored as bytes now: what the caller does to its objects later is not in the memo
        self._store[key] = (True, pickle.dumps(value, protocol=pickle.HIGHEST_PROTOCOL))
        self.planned += 1
        return value
