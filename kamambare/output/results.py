"""results.json: the planned gait cycle for other tools (schema ``kamambare.plan/1``).

Built from the planner's ``list[StageResult]``, the :class:`~kamambare.gait.scenario.Scenario`
and the motor parameters.  The layout is documented in ``docs/results-schema.md``.

Energies of one stage (time grid of :mod:`kamambare.optimise.stage_result`: Δt = t_f / N, the
electrical series i_a, V_a sampled at t_1..t_N, u constant on each interval, so the sums
are the optimiser's own rectangle rule (5.29)–(5.30)):

* ``joule_energy_J``        = Σ_joints Σ_j R_a i_a(t_j)² Δt          (moving motors) [J]
* ``holding_joule_energy_J``= Σ_hold Σ_j R_a i_h(t_j)² Δt            (motors that hold the
  grounded legs during a swing; a stalled motor has V = R_a i, so this is also its
  electrical energy).  When the stage has no holding series, the planner's scalar is used.
* ``electrical_energy_J``   = Σ_joints Σ_j V_a(t_j) i_a(t_j) Δt + holding_joule_energy_J:
  the net energy at the motor terminals (negative contributions are regenerated).
* ``charge_Ah``             = (Σ_joints Σ_j |i_a| Δt + Σ_hold Σ_j |i_h| Δt) / 3600 [A h]
* ``peak_current_A``        = max |i_a| over the moving motors and samples [A]
* ``peak_total_current_A``  = max_j Σ_joints |i_a(t_j)| (the quantity capped in §6.5) [A]

JSON never holds NaN or ±inf (``allow_nan=False``): an undefined value (e.g. a Lipschitz
bound that was not computed) is written as ``null``.
"""

from __future__ import annotations

import json
import math
import os
import tempfile
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from .. import __version__
from ..errors import InputError
from ..optimise.stage_result import StageResult
from ..optimise.time_grid import UNIFORM, times_of  # noqa: F401  (times_of: for kamambare.check, a layer below)
from ..robot.model import JOINT_NAMES
from ..robot.params import Battery, MotorParams

SCHEMA = "kamambare.plan/1"
NQ, NV = 23, 22


def _finite_or_none(x: float | None) -> float | None:
    if x is None:
        return None
    x = float(x)
    return x if math.isfinite(x) else None


def _jsonable(obj: Any) -> Any:
    """Plain JSON values from what a planner may put in free-form fields (numpy scalars and
    arrays, tuples); non-finite floats become None."""
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return _jsonable(obj.tolist())
    if isinstance(obj, np.generic):
        obj = obj.item()
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if obj is None or isinstance(obj, (str, int, bool)):
        return obj
    return str(obj)


def _series(a: np.ndarray | None, shape: tuple[int, ...], what: str) -> list:
    if a is None:
        raise InputError("missing series", series=what)
    arr = np.asarray(a, dtype=float)
    if arr.shape != shape:
        raise InputError(f"shape {arr.shape}, expected {shape}", series=what)
    if not np.all(np.isfinite(arr)):
        bad = np.argwhere(~np.isfinite(arr))[0].tolist()
        raise InputError(f"non-finite value at index {bad}", series=what)
    return arr.tolist()


def stage_energies(stage: StageResult, motor: MotorParams) -> dict[str, float | None]:
    """Energy, charge and current peaks of one stage (see the module docstring for the sums).

    Units: J, J, J, A h, A h, A, A.  Motor side: i_a and V_a are armature quantities.
    ``holding_charge_Ah`` is the holding motors' part of ``charge_Ah``; it is None when the
    stage carries a holding energy but no holding current series (then ``charge_Ah`` leaves
    it out).
    """
    if stage.joints:
        cur = np.array([j.current for j in stage.joints], dtype=float)  # (n_joints, N)
        volt = np.array([j.voltage for j in stage.joints], dtype=float)
    else:
        cur = volt = np.zeros((0, stage.N))
    joule = motor.R_a * stage.integral((cur**2).T)  # Σ_j x_j Δt_j (uniform: Σ x · Δt)
    if stage.holding_current is not None and np.size(stage.holding_current):
        hold = np.asarray(stage.holding_current, dtype=float)  # (N, holding motors)
        holding = motor.R_a * stage.integral(hold**2)
        hold_charge = stage.integral(np.abs(hold))
    else:
        # Without the series only the planner's energy is known; its charge is not (null).
        holding = float(stage.holding_joule_energy_J)
        hold_charge = 0.0 if holding == 0.0 else None
    return {
        "joule_energy_J": float(joule),
        "holding_joule_energy_J": float(holding),
        "electrical_energy_J": stage.integral((volt * cur).T) + holding,
        "charge_Ah": (stage.integral(np.abs(cur).T) + (hold_charge or 0.0)) / 3600.0,
        "holding_charge_Ah": None if hold_charge is None else hold_charge / 3600.0,
        "peak_current_A": float(np.max(np.abs(cur))) if cur.size else 0.0,
        "peak_total_current_A": float(np.max(np.sum(np.abs(cur), axis=0))) if cur.size else 0.0,
    }


def _stage_dict(stage: StageResult, motor: MotorParams) -> dict[str, Any]:
    N = stage.N
    where = f"stage {stage.name!r}"
    joints = []
    for j in stage.joints:
        w = f"{where} joint {j.name}"
        joints.append({
            "name": j.name,
            "role": j.role,
            "I_max": float(j.I_max),
            "theta_min": float(j.theta_min),
            "theta_max": float(j.theta_max),
            "theta": _series(j.theta, (N + 1,), f"{w} theta"),
            "dtheta": _series(j.dtheta, (N + 1,), f"{w} dtheta"),
            "ddtheta": _series(j.ddtheta, (N,), f"{w} ddtheta"),
            "u": _series(j.u, (N,), f"{w} u"),
            "tau_load": _series(j.tau_load, (N,), f"{w} tau_load"),
            "current": _series(j.current, (N,), f"{w} current"),
            "voltage": _series(j.voltage, (N,), f"{w} voltage"),
        })
        if getattr(j, "tau_drive", None) is not None:  # the drive's torque (kamambare.mechanics.drive)
            joints[-1]["tau_drive"] = _series(j.tau_drive, (N,), f"{w} tau_drive")
    out: dict[str, Any] = {
        "name": stage.name,
        "kind": stage.kind,
        "legs": [int(x) for x in stage.legs],
        "grounded": [int(x) for x in stage.grounded],
        "method": stage.method,
        "t_f": float(stage.t_f),
        "N": int(N),
        # Δt [s] of a uniform grid; a graded grid (kamambare.optimise.time_grid) writes its pieces and
        # every interval's Δt_j ("dts") instead, and "dt" is null
        "dt": float(stage.dt) if stage.uniform else None,
        "grid": stage.grid.to_list(),
        **({} if stage.uniform else {"dts": [float(x) for x in stage.dts]}),
        "t_f_extensions": _jsonable(list(stage.t_f_extensions)),
        "iterations": int(stage.iterations),
        "converged": bool(stage.converged),
        "residual_history": [_finite_or_none(x) for x in stage.residual_history],
        "lipschitz_bound": _finite_or_none(stage.lipschitz_bound),
        "spectral_radius": _finite_or_none(stage.spectral_radius),
        "t_proc_s": float(stage.t_proc_s),
        "q": _series(stage.q, (N + 1, NQ), f"{where} q"),
        "v": _series(stage.v, (N + 1, NV), f"{where} v"),
        "a": _series(stage.a, (N, NV), f"{where} a"),
        "joints": joints,
        "closure_residual_max": float(stage.closure_residual_max),
        "fixed_point_joule_energy_J": _finite_or_none(stage.fixed_point_joule_energy_J),
        "coupled_joule_energy_J": _finite_or_none(stage.coupled_joule_energy_J),
        "notes": _jsonable(list(stage.notes)),
    }
    out["contact_model"] = str(stage.contact_model)
    if stage.twin is not None:  # planned from a twin stage's plans, verified (kamambare.gait.twin)
        out["twin"] = _jsonable(stage.twin)
    if getattr(stage, "second_order", None) is not None:  # a support stage's second-order test (kamambare.optimise.second_order)
        out["second_order"] = _jsonable(stage.second_order)
    if stage.gripper_wrench is not None:
        out["gripper_wrench"] = {leg: _series(np.asarray(w, float), (N, 6), f"{where} gripper_wrench {leg}")
                                 for leg, w in stage.gripper_wrench.items()}
    out["wrench_bounds"] = _jsonable(stage.wrench_bounds)
    if stage.holding_current is not None:
        hc = np.asarray(stage.holding_current, dtype=float)
        if hc.ndim != 2:
            raise InputError(f"shape {hc.shape}, expected (N, n_hold)", series=f"{where} holding_current")
        out["holding_current"] = _series(hc, (N, hc.shape[1]), f"{where} holding_current")
    out.update(stage_energies(stage, motor))
    _add_books(out, stage)
    return out


#: The stage's books written by kamambare.gait.accounting and kamambare.gait.grid.
BOOK_KEYS = ("energy_balance", "battery", "active_constraints", "constraints", "grid_error_estimate",
             "grid_adaptive")


def _add_books(out: dict[str, Any], stage: StageResult) -> None:
    """The drive's figures: the energy balance, the battery's side (its charge, through the
    H-bridge PWM drive, replaces Σ|i_a| Δt, which stays as ``armature_charge_Ah``), the active
    constraints and the constraints used, the grid-error estimate (docs/results-schema.md)."""
    out["armature_charge_Ah"] = out["charge_Ah"]
    for key in BOOK_KEYS:
        val = getattr(stage, key, None)
        if val is not None:
            out[key] = _jsonable(val)
    bat = getattr(stage, "battery", None)
    if bat is not None:
        out["charge_Ah"] = float(bat["charge_Ah"])
        out["battery_energy_J"] = float(bat["energy_J"])


class StageEncoder:
    """Each stage's entry of results.json built and JSON-encoded as soon as the stage is planned
    (:meth:`add`, the planner's ``on_result``), so that :func:`build_results` and
    :func:`write_results` only assemble them: on the command line the encoding (≈ 0.1–0.2 s of
    float formatting for a cycle at N = 100–200) then runs while the worker processes still plan,
    not after them.  The document written is byte for byte the one built at the end.

    An entry is used only for the very StageResult it was made from, unchanged since
    (:meth:`entry` compares the object and :func:`_fingerprint`: its scalars, its notes and its
    grid record, and its series and records by identity — what the planner or a caller could still
    change after a stage arrives; a change anywhere else is a mutation of a planned stage, which
    nothing does); a stage whose entry could not be built here (a non-finite series) is built at the
    end, where its error is raised as before."""

    def __init__(self, scenario: Any, motor: MotorParams | None = None) -> None:
        self.scenario = scenario
        self.motor = scenario.motor_params() if motor is None else motor
        self._done: dict[int, tuple[StageResult, tuple, dict[str, Any], str]] = {}  # id(stage) → entry
        self._texts: dict[int, str] = {}  # id(stage dict) → its JSON text

    def add(self, k: int, stage: StageResult) -> None:
        """Build and encode ``stage``'s entry (``k``: its index, unused; the planner's signature)."""
        try:
            d = _stage_entry(stage, self.motor, self.scenario)
            text = _dumps(d)
        except (InputError, ValueError):
            return  # (built again, and its error raised, by build_results)
        self._done[id(stage)] = (stage, _fingerprint(stage), d, text)

    def entry(self, stage: StageResult, motor: MotorParams) -> dict[str, Any]:
        got = self._done.get(id(stage))
        if got is not None and got[0] is stage and got[1] == _fingerprint(stage) and motor is self.motor:
            self._texts[id(got[2])] = got[3]
            return got[2]
        return _stage_entry(stage, motor, self.scenario)

    def text(self, stage_dict: dict[str, Any]) -> str | None:
        """The JSON text of an entry :meth:`entry` returned, or None."""
        return self._texts.get(id(stage_dict))


def _fingerprint(stage: StageResult) -> tuple:
    """What tells a StageResult changed since its entry was made: its scalars, its notes, its grid
    record (by value), its series and energy records (by identity)."""
    return (float(stage.t_proc_s), bool(stage.converged), stage.method, stage.iterations, len(stage.notes),
            stage.notes[-1] if stage.notes else None, repr(getattr(stage, "grid_error_estimate", None)),
            id(stage.q), id(getattr(stage, "energy_balance", None)), id(getattr(stage, "joints", None)))


def _dumps(x: Any) -> str:
    """results.json's JSON text of ``x``: compact, no NaN (the one encoding, so that entries encoded
    apart splice into the document byte for byte)."""
    return json.dumps(x, allow_nan=False, separators=(",", ":"))


def _stage_entry(stage: StageResult, motor: MotorParams, scenario: Any) -> dict[str, Any]:
    d = _stage_dict(stage, motor)
    _add_swing_targets([d], scenario)
    return d


def build_results(
    stages: Sequence[StageResult],
    scenario: Any,
    motor: MotorParams | None = None,
    battery: Battery | None = None,
    planning: dict[str, float] | None = None,
    encoder: StageEncoder | None = None,
) -> dict[str, Any]:
    """The results.json document (a plain dict of lists, numbers, strings, null).

    ``scenario`` is a :class:`kamambare.gait.scenario.Scenario`; ``motor`` defaults to its motor
    parameters; ``battery`` to the 12 V, 14 Ah battery of appendix F; ``planning``, when
    given, ``{"wall_s": ..., "jobs": ...}``: how long the whole plan took and on how many
    processes.  ``encoder``: the stages' entries built while planning (:class:`StageEncoder`;
    pass it to :func:`write_results` too).
    """
    from ..optimise.coupled import FLAT_STEP_FACTOR, STEP_TOL  # (loaded already: the stages were planned)

    if not stages:
        raise InputError("no stages to write")
    if encoder is not None and motor is None:
        motor = encoder.motor
    motor = scenario.motor_params() if motor is None else motor
    battery = Battery() if battery is None else battery
    sd = [encoder.entry(s, motor) if encoder is not None else _stage_entry(s, motor, scenario) for s in stages]
    p0 = np.asarray(stages[0].q[0, :3], dtype=float)  # type: ignore[index]
    p1 = np.asarray(stages[-1].q[-1, :3], dtype=float)  # type: ignore[index]
    disp = p1 - p0
    cycle = float(sum(s["t_f"] for s in sd))
    charge = float(sum(s["charge_Ah"] for s in sd))
    lim = scenario.limits
    totals = {
        "t_proc_s": float(sum(s["t_proc_s"] for s in sd)),
        "joule_energy_J": float(sum(s["joule_energy_J"] for s in sd)),
        "holding_joule_energy_J": float(sum(s["holding_joule_energy_J"] for s in sd)),
        "electrical_energy_J": float(sum(s["electrical_energy_J"] for s in sd)),
        "charge_Ah": charge,
        "armature_charge_Ah": float(sum(s["armature_charge_Ah"] for s in sd)),
        "battery_energy_J": float(sum(s.get("battery_energy_J", 0.0) for s in sd)),
        "battery_capacity_Ah": float(battery.capacity_Ah),
        "battery_share": charge / battery.capacity_Ah,
        "platform_displacement_m": disp.tolist(),
        "platform_displacement_norm_m": float(np.linalg.norm(disp)),
        "cycle_time_s": cycle,
        "mean_speed_m_s": float(np.linalg.norm(disp)) / cycle,
        "converged": all(s["converged"] for s in sd),
    }
    solves = [s["energy_balance"]["drive_solve"] for s in sd
              if isinstance(s.get("energy_balance"), dict) and "drive_solve" in s["energy_balance"]]
    if solves:  # the drive model's smoothing over the stages that were solved with it
        totals["drive_exact_model_joule_J"] = float(sum(d["exact_model_joule_J"] for d in solves))
        totals["drive_smoothing_error_J"] = float(sum(d["smoothing_error_J"] for d in solves))
        totals["drive_smoothing_relative_error_max"] = float(max(d["smoothing_relative_error"] for d in solves))
    if planning is not None:
        totals["planning_wall_s"] = float(planning["wall_s"])
        totals["planning_jobs"] = int(planning["jobs"])
    st = scenario.start
    return {
        "schema": SCHEMA,
        "kamambare_version": __version__,
        "joint_names": list(JOINT_NAMES),
        "motor": {
            "R_a": motor.R_a, "K_m": motor.K_m, "K_b": motor.K_b, "J_m": motor.J_m,
            "B_m": motor.B_m, "r": 1.0 / scenario.robot.gear_ratio, "V_max": motor.V_max,
        },
        "gravity": [float(x) for x in scenario.gravity],
        # the [drive] the plan was made with (kamambare.mechanics.drive.DriveParams's fields)
        "drive": {k: getattr(scenario.drive, k) for k in scenario.drive.__dataclass_fields__},
        "limits": {k: float(getattr(lim, k)) for k in lim.__dataclass_fields__},
        "optimizer": {**{k: getattr(scenario.optimizer, k) for k in scenario.optimizer.__dataclass_fields__ if k != "grid"},
                      "grid": getattr(scenario.optimizer, "grid", UNIFORM).to_list(),  # (each stage's own: stages[i].grid)
                      "sqp_step_tol": STEP_TOL, "sqp_flat_step_tol": FLAT_STEP_FACTOR * STEP_TOL},
        "scenario": {
            "source": scenario.source,
            "description": scenario.description,
            "urdf": str(scenario.robot.urdf) if scenario.robot.urdf else "",
            "surface_normal": [float(x) for x in st.surface_normal],
            "start_grips": {f"leg{i + 1}": [float(x) for x in g] for i, g in enumerate(st.grips)},
            "deviations": list(scenario.deviations),
        },
        "stages": sd,
        "totals": totals,
        **({"gait": scenario.gait} if getattr(scenario, "gait", None) is not None else {}),
    }


#: (stands for the stages' array in the document while its other parts are encoded)
_STAGES_MARK = "\x00kamambare:stages\x00"


def _encode(results: dict[str, Any], encoder: StageEncoder | None) -> str:
    """The document's JSON text; the stage entries ``encoder`` encoded already spliced in as they
    are (the encoder's output is compositional: a list is ``[`` + its items joined by ``,`` + ``]``,
    so the text is the one of encoding the whole document at once)."""
    stages = results.get("stages")
    texts = None if encoder is None or not isinstance(stages, list) else [encoder.text(d) for d in stages]
    if not texts or any(t is None for t in texts):
        return _dumps(results)
    head = _dumps({**results, "stages": _STAGES_MARK})
    mark = _dumps(_STAGES_MARK)
    if head.count(mark) != 1:  # (the mark elsewhere in the document: encode it whole)
        return _dumps(results)
    return head.replace(mark, "[" + ",".join(texts) + "]")  # type: ignore[arg-type]


def write_results(path: str | Path, results: dict[str, Any], encoder: StageEncoder | None = None) -> Path:
    """Write ``results`` as JSON to ``path`` atomically (temporary file + rename); ``encoder``:
    the :class:`StageEncoder` ``results`` was built with (its stages' texts are used as they are).

    Raises ValueError (a bug, not an input error) if the document holds NaN or inf.
    """
    path = Path(path)
    text = _encode(results, encoder)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            f.write(text)
            f.write("\n")
        # mkstemp creates the file private (0600); a results file is for other tools and users
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


# --------------------------------------------------------------------------- reading

_STAGE_KEYS = (
    "name", "kind", "legs", "grounded", "method", "t_f", "N", "dt", "t_f_extensions", "iterations",
    "converged", "residual_history", "lipschitz_bound", "t_proc_s", "q", "v", "a", "joints",
    "joule_energy_J", "holding_joule_energy_J", "electrical_energy_J", "charge_Ah",
    "peak_current_A", "peak_total_current_A", "closure_residual_max",
)
_JOINT_KEYS = ("name", "role", "I_max", "theta_min", "theta_max", "theta", "dtheta", "ddtheta",
               "u", "tau_load", "current", "voltage")
_TOTAL_KEYS = ("t_proc_s", "joule_energy_J", "holding_joule_energy_J", "electrical_energy_J",
               "charge_Ah", "battery_share", "platform_displacement_m", "platform_displacement_norm_m",
               "cycle_time_s", "mean_speed_m_s")


def _need(d: Any, keys: Sequence[str], where: str, src: str) -> None:
    if not isinstance(d, dict):
        raise InputError("must be an object", file=src, key=where)
    for k in keys:
        if k not in d:
            raise InputError("missing key", file=src, key=f"{where}.{k}" if where else k)


def _check_array(val: Any, shape: tuple[int, ...], key: str, src: str) -> None:
    try:
        arr = np.asarray(val, dtype=float)
    except (TypeError, ValueError):
        raise InputError("not a numeric array", file=src, key=key) from None
    if arr.shape != shape:
        raise InputError(f"shape {arr.shape}, expected {shape}", file=src, key=key)
    if not np.all(np.isfinite(arr)):
        raise InputError("non-finite value", file=src, key=key)


def validate_results(doc: Any, src: str = "<results>") -> dict[str, Any]:
    """Check the structure of a results document (keys, schema, array shapes); return it."""
    _need(doc, ("schema", "joint_names", "motor", "gravity", "stages", "totals"), "", src)
    if doc["schema"] != SCHEMA:
        raise InputError(f"schema must be {SCHEMA!r}, got {doc['schema']!r}", file=src, key="schema")
    if list(doc["joint_names"]) != list(JOINT_NAMES):
        raise InputError("joint names differ from kamambare.robot.model.JOINT_NAMES", file=src, key="joint_names")
    _need(doc["motor"], ("R_a", "K_m", "K_b", "J_m", "B_m", "r", "V_max"), "motor", src)
    _check_array(doc["gravity"], (3,), "gravity", src)
    if not isinstance(doc["stages"], list) or not doc["stages"]:
        raise InputError("must be a non-empty array", file=src, key="stages")
    for i, s in enumerate(doc["stages"]):
        w = f"stages[{i}]"
        _need(s, _STAGE_KEYS, w, src)
        N = s["N"]
        if not isinstance(N, int) or N < 1:
            raise InputError(f"must be a positive integer, got {N!r}", file=src, key=f"{w}.N")
        _check_array(s["q"], (N + 1, NQ), f"{w}.q", src)
        _check_array(s["v"], (N + 1, NV), f"{w}.v", src)
        _check_array(s["a"], (N, NV), f"{w}.a", src)
        if s.get("dts") is not None:  # a graded grid's interval lengths [s], summing to t_f
            _check_array(s["dts"], (N,), f"{w}.dts", src)
            d = np.asarray(s["dts"], float)
            if not (np.all(d > 0) and abs(float(d.sum()) - float(s["t_f"])) <= 1e-9 * max(1.0, float(s["t_f"]))):
                raise InputError("dts must be positive and sum to t_f", file=src, key=f"{w}.dts")
        elif s["dt"] is None:
            raise InputError("dt is null but no dts are given", file=src, key=f"{w}.dt")
        for k, j in enumerate(s["joints"]):
            wj = f"{w}.joints[{k}]"
            _need(j, _JOINT_KEYS, wj, src)
            for name in ("theta", "dtheta"):
                _check_array(j[name], (N + 1,), f"{wj}.{name}", src)
            for name in ("ddtheta", "u", "tau_load", "current", "voltage"):
                _check_array(j[name], (N,), f"{wj}.{name}", src)
    _need(doc["totals"], _TOTAL_KEYS, "totals", src)
    return doc


def read_results(path: str | Path) -> dict[str, Any]:
    """Load and validate results.json (InputError naming the file and key on any problem)."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise InputError("results file not found", file=str(p)) from None
    except OSError as exc:
        raise InputError(f"cannot read: {exc.strerror}", file=str(p)) from None
    try:
        doc = json.loads(text, parse_constant=_reject_constant)
    except json.JSONDecodeError as exc:
        raise InputError(f"malformed JSON: {exc}", file=str(p)) from None
    return validate_results(doc, str(p))


def _reject_constant(name: str) -> float:
    raise json.JSONDecodeError(f"{name} is not valid in results.json", name, 0)


def stage_time_offsets(results: dict[str, Any]) -> list[float]:
    """Start time of each stage in the cycle [s] (stages run one after the other)."""
    out, t = [], 0.0
    for s in results["stages"]:
        out.append(t)
        t += float(s["t_f"])
    return out


def _add_swing_targets(stage_dicts: list[dict[str, Any]], scenario: Any) -> None:
    """Each swing stage's scenario targets, for the figures: ``grip_target`` (world [m]) and
    ``lift_height_m`` (the via-point's height above the midpoint of start and target, at
    t_f/2).  Matched to the scenario's stages by name; a stage not found gets neither key."""
    specs = {sp.name: sp for sp in getattr(scenario, "stages", ())}
    for d in stage_dicts:
        sp = specs.get(d["name"])
        if sp is None or d["kind"] != "swing" or getattr(sp, "grip_target", None) is None:
            continue
        d["grip_target"] = [float(x) for x in sp.grip_target]
        d["lift_height_m"] = float(getattr(sp, "lift_height", 0.0))
