"""How the default scenario's numbers are derived (a walk within the real mobility).

The thesis's walk (fig. 6.2, §6.5) moves P 0.39 m along y on legs 1 and 3 and
then on to P(IV) = [0.45, 0.68, 0.231]; SPEC §3 and
``tests/gait/test_walk_design.py`` show that a support stage on two diagonal legs has
two degrees of freedom, that the platform then translates *across* its own
diagonal (rising, level) and hardly at all along it, and that the closure is
lost beyond ≈0.16 m from the symmetric stance, which is itself a constraint
singularity.  So the default walk zig-zags:

* stage I carries P across the 1–3 diagonal, along u24 (towards leg 2), from an
  offset s_min to s_max (never through the singular s = 0); the body rises;
* legs 2 and 4 then land where, at the start of stage III, the 2–4 stance is
  the 1–3 stance at s_max turned by 90°: stage III carries P across the 2–4
  diagonal along −u13 from offset s_max back to s_min; the body comes down to
  the start height;
* legs 1 and 3 lift and land again so that the next cycle's stage I starts as
  this one did.

Net: P advances (s_max − s_min)·√2 along +y per cycle, ending at the start
height.  P(0) = [0.392, 0, 0.231] as printed; the grips follow from it (the
thesis's {O} at A_1 cannot hold: that stance would need grippers 0.392 m from P).

``design_default_walk()`` returns the scenario text; ``scripts/design_default_scenario.py``
writes it to ``kamambare/data/default_scenario.toml``, and a test checks that
the packaged file still equals what this derivation gives.
"""

from __future__ import annotations

import math

import numpy as np
import pinocchio as pin
from scipy.optimize import brentq

from ..mechanics.closed_chain import solve_platform_displacement, symmetric_stance
from ..mechanics.drive import DriveParams
from ..robot.model import build_robot_model, leg_index
from ..robot.params import DEFAULT

U13 = np.array([math.cos(-math.pi / 4), math.sin(-math.pi / 4)])  # from P towards leg 1
U24 = np.array([math.cos(math.pi / 4), math.sin(math.pi / 4)])  # from P towards leg 2


def _A(model: pin.Model, data: pin.Data, q: np.ndarray, leg: int) -> np.ndarray:
    pin.framesForwardKinematics(model, data, q)
    return data.oMf[leg_index(model, leg).frame_A].translation.copy()


def _stance(model, q2: float, s: float) -> tuple[np.ndarray, float]:
    """The 1–3 stance at across-offset s [m] (P displaced s along u24 from the
    symmetric stance with the knee at q2, link 5 vertical): (q, height of P)."""
    q_sym = symmetric_stance(q2, -math.pi / 2 - q2, model)
    data = model.createData()
    z_grip = _A(model, data, q_sym, 1)[2]
    q = solve_platform_displacement((1, 3), q_sym, s * U24, model=model, stage="design")
    return q, float(q[2] - z_grip)


def _fmt(v) -> str:
    # points on the surface come out of the closure at |z| ~ 1e-13: write them as on it
    return "[" + ", ".join(repr(0.0 if abs(float(x)) < 1e-9 else float(x)) for x in v) + "]"


def design_default_walk(p0_xy=(0.392, 0.0), height: float = 0.231, s_min: float = 0.02,
                        s_max: float = 0.15, hover: float = 0.05, lift: float = 0.05,
                        lift_to: float = 0.10) -> dict:
    """The default walk's numbers (world frame, surface z = 0, normal +z) as a dict."""
    model = build_robot_model()
    data = model.createData()
    q2 = brentq(lambda x: _stance(model, x, s_min)[1] - height, 0.3, 0.9, xtol=1e-14)
    qa, h_min = _stance(model, q2, s_min)
    qb, h_max = _stance(model, q2, s_max)
    z_grip = _A(model, data, symmetric_stance(q2, -math.pi / 2 - q2, model), 1)[2]
    offset = np.r_[np.asarray(p0_xy) - qa[:2], -z_grip]

    def world(q: np.ndarray) -> np.ndarray:
        out = q.copy()
        out[:3] += offset
        return out

    qa_w, qb_w = world(qa), world(qb)
    idx = {leg: list(leg_index(model, leg).idx_q) for leg in (1, 2, 3, 4)}

    def landing(q_pose: np.ndarray, leg: int, joints: np.ndarray) -> np.ndarray:
        q = q_pose.copy()
        q[idx[leg]] = joints
        return _A(model, data, q, leg)

    def hovering(q_pose: np.ndarray, leg: int, h_platform: float, hover: float = hover) -> np.ndarray:
        """The gripper point ``hover`` above the surface, link 5 vertical, same q1, q4:
        with the platform level, c23 = 0 and z_A − z_E = L3 s2 − L̄4 (eq. 2.20), so
        s2 = (hover − h + L̄4)/L3.  (A lift cannot go straight up with link 5 vertical:
        q2 alone sets both the reach and the height; it moves inwards as it rises.)"""
        geo = DEFAULT.geometry
        s2 = (hover - h_platform + geo.L4bar) / geo.L3
        j = q_pose[idx[leg]].copy()
        j[1] = math.asin(s2)
        j[2] = -math.pi / 2 - j[1]
        return landing(q_pose, leg, j)

    grips = {leg: _A(model, data, qa_w, leg) for leg in (1, 3)}
    for leg in (2, 4):  # in the air at the start, hovering where the stance would put them
        grips[leg] = hovering(qa_w, leg, h_min)

    # legs 2, 4 land as legs 1, 3 stand at s_max, turned by 90° and mirrored (q1 → −q1):
    # then P is s_max from the 2–4 line on the +u13 side and stage III moves it along −u13.
    j1b, j3b = qb[idx[1]], qb[idx[3]]
    land2 = landing(qb_w, 2, np.r_[-j1b[0], j1b[1], j1b[2], 0.0])
    land4 = landing(qb_w, 4, np.r_[-j3b[0], j3b[1], j3b[2], 0.0])
    p_I = qb_w[:2]
    across = (p_I - 0.5 * (land2[:2] + land4[:2])) @ U13
    assert abs(across - s_max) < 1e-9, across  # P on the +u13 side of the 2–4 line, s_max away
    p_III = p_I - (s_max - s_min) * U13
    # legs 1, 3 land for the next cycle's 1–3 stance at s_min (P then on the −u24 side... as at the start)
    q_III = qa_w.copy()  # the platform pose at the end of III equals the start's, moved to p_III
    q_III[:2] = p_III
    j1a, j3a = qa[idx[1]], qa[idx[3]]
    land1 = landing(q_III, 1, j1a)
    land3 = landing(q_III, 3, j3a)
    # legs 1, 3 lift while P is high (h_max) and ride locked while stage III lowers it to h_min:
    # they must lift by more than h_max − h_min to stay clear of the surface.
    assert lift_to > h_max - h_min + 0.02, (lift_to, h_max - h_min)
    lifts = {leg: hovering(qb_w, leg, h_max, lift_to) for leg in (1, 3)}
    return {
        "lifts": lifts,
        "q2_stance": q2, "h_min": h_min, "h_max": h_max,
        "P0": qa_w[:3], "P_I": qb_w[:3], "P_III": np.r_[p_III, qa_w[2]],
        "grips": grips, "land": {1: land1, 2: land2, 3: land3, 4: land4},
        "lift": lift, "hover": hover, "lift_to": lift_to, "s_min": s_min, "s_max": s_max,
    }


def default_scenario_toml(d: dict | None = None) -> str:
    d = design_default_walk() if d is None else d
    g, land = d["grips"], d["land"]
    hover = d["hover"]
    disp = d["P_III"] - d["P0"]
    return TEMPLATE.format(
        P0=_fmt(d["P0"]), g1=_fmt(g[1]), g2=_fmt(g[2]), g3=_fmt(g[3]), g4=_fmt(g[4]),
        PI=_fmt(d["P_I"][:2]), PIII=_fmt(d["P_III"][:2]),
        l1=_fmt(land[1]), l2=_fmt(land[2]), l3=_fmt(land[3]), l4=_fmt(land[4]),
        u1=_fmt(d["lifts"][1]), u3=_fmt(d["lifts"][3]), lift=repr(d["lift"]),
        s_min=d["s_min"], s_max=d["s_max"], q2=d["q2_stance"], h_max=d["h_max"],
        dy=disp[1], dz=disp[2], hover=hover, lift_to=d["lift_to"], drop=d["h_max"] - d["h_min"],
        eta_f=repr(DriveParams().efficiency_driving), eta_b=repr(DriveParams().efficiency_driven),
    )


TEMPLATE = '''# The default gait cycle of the Kamambaré (thesis ch. 6, fig. 6.2): a forward walk.
# Generated by `python scripts/design_default_scenario.py` from kamambare/gait/walk_design.py, which
# says how every number is derived; tests/gait/test_walk_design.py checks this file is up to date.
# Units: SI (m, s, rad, A, V); world frame with z along the surface normal, the surface at z = 0.
schema = "kamambare.scenario/1"
description = "One cycle of the Kamambare walk (fig. 6.2, table 6.3) on a horizontal surface, zig-zagging within the support mobility"

[robot]
urdf = ""            # empty: the packaged urdf/kamambare.urdf
gear_ratio = 719.0   # Tamiya 70103 at 719:1 (r = 1/719, joint/motor): the ratio that holds the platform at 3.5 A

[motor]              # overrides of kamambare.robot.params.MotorParams (RS-540, table D.1)
J_m = 5.0e-6         # [kg m^2] rotor + gearbox input stage; not given in the thesis (estimate in params.py)

[gravity]
vector = [0.0, 0.0, -9.81]   # [m/s^2], world frame

[optimizer]          # table 6.3 and section 5.3
N = 200              # every stage's Joule loss within 1 % per doubling here (docs/drive-and-grid.md, *The grid*; the check below);
                     # the two lifts of III have N = 400 of their own
grid_check = true    # plan every stage again at 2N and refuse a stage whose loss moves > grid_tolerance
grid_reference = "double" # the 2N plan, solved (from the N plan's prolongation): the N/2 plan's change does not bound the 2N change under the drive (docs/drive-and-grid.md, *Where it stands*)
grid_tolerance = 0.01
xi = 1e-7            # [N m] stop when the infinity norm of T^k - T^(k-1) <= xi (5.40)
max_iterations = 60
method = "auto"      # "auto" (fixed point, then the coupled SQP if it does not converge) | "fixed-point" | "coupled"
t_f_growth = 1.25    # t_f <- 1.25 t_f while a dependent joint breaks its motor limits (figs. 6.22-6.23)
t_f_max_factor = 4.0 # give up (exit 3) past 4 x the requested t_f

[clearance]          # kamambare/mechanics/clearance.py: constraints of the coupled SQP, not margins
height_m = 0.02      # the gripper point A at least 0.02 m above the surface in a swing (no thesis value)
ramp_fraction = 0.25 # ... reached 0.25 t_f after leaving a grip, kept until 0.25 t_f before the next
ramp = "quadratic"   # h_min (tau/t_r)^2 at time tau from a grip: a grip is left and reached at rest, so a bounded acceleration (the linear ramp's grows with N)
self_collision = true     # Coal on the URDF's collision bodies at every sample (120 pairs)
closure_margin_rad = 0.02 # the one remaining margin: a support stage's independent joints within start-target +- 0.02 rad (the closure's domain)

[limits]             # table 6.3, section 6.5, fig. 6.24
I_max_support_A = 3.5
I_max_swing_A = 2.8
V_max_V = 12.0
total_current_stage_A = 14.0
total_current_swing_leg_A = 7.0

[contact]            # how a gripping leg passes load to the surface (kamambare/mechanics/contact.py)
model = "grasp"      # "grasp": 6D weld, bounded gripper wrench, min sum R_a i^2 over all motors | "thesis" | "weld"
# grasp bounds: estimates from the gripper's assumed motor (RS-540, 719:1 at 3.5 A, gear efficiency 0.5) and
# geometry (jaw lever 0.05 m, pads 0.04 m / 0.01 m, mu 0.3): robot/params.py GripperEstimate (the thesis gives none)
mu = 0.3             # friction coefficient at the pads (linearised pyramid, 4 facets inscribed in the cone)
normal_pull_N = 99.65     # 2 mu F_c: the jaws hold by friction against a pull-off
normal_push_N = 162.65    # 2 m g: a design margin on pushing into the surface
clamp_N = 332.18          # 2 F_c: the normal pressure the friction pyramid counts on
bending_Nm = 6.64         # F_c x pad length, about each tangent axis (swing II (l=2) needs 5.01)
torsion_Nm = 1.00         # 2 mu F_c x pad radius
tracking_margin = 0.03    # the plan keeps each wrench row within 3 % of its bound: the joint loops' share (kamambare simulate)
thesis_reading = "least_norm_torque"   # (4.13) as printed: least-norm torque over the squeeze E1-E3 | "least_force"

[drive]              # battery -> H-bridge PWM -> RS-540 -> Tamiya 70103 -> joint (kamambare/mechanics/drive.py)
# the RS-540 / 70103 drive (no `ideal = true`): its defaults, listed below. `ideal = true` here, or no [drive]
# section at all, plans with the thesis's lossless drive (regeneration credited through a lossless bridge):
# examples/ideal-cycle.toml is this file with it (and stage I, IV back on the ideal drive's grid, its grid check at
# N/2). Under the drive stage I is on its adaptive onset window (its grid key) and IV at N = 400 so that every stage
# is within the grid tolerance at 2N; the cycle then plans ≈ 6-8x slower than with the ideal drive, and its 2N
# grid check ≈ 4x more (docs/drive-and-grid.md)
# efficiency_driving = {eta_f}   # 0.9^7: 7 plastic spur meshes (101/269/719 = 2 (8/3)^n, n = 4, 5, 6) at 0.9, the catalogue figure per mesh
# efficiency_driven = {eta_b}    # (2 - 1/0.9)^7 back-driven (a Coulomb friction angle per mesh); <= 0 would be self-locking
# coulomb_Nm = 0.0               # beta of (4.26) at the joint: the thesis gives no value (the gears' friction is in the efficiencies)
# viscous_Nms = 0.0              # gamma of (4.26): no value either (the rotor's own viscous friction is B_m)
# regeneration = false           # a 719:1 plastic train hardly back-drives and the bridge's body diodes dump what comes back
# bridge_efficiency = 0.95       # MOSFET H-bridge at a few A: conduction and switching losses of a few per cent
# rest_speed = 0.001             # [rad/s] slower counts as a static hold (0.72 rad/s at the rotor: held by cogging and brushes)
# smoothing_start = 0.00625      # [rad/s] the optimiser's smoothing band, from the ideal drive's optimum (the widest meeting the tolerance here)
# smoothing_speed_rad_s = 0.003125   # [rad/s] the narrowest band it halves to while the smoothing error exceeds the tolerance
# smoothing_tolerance = 0.005    # |smooth - exact switching model| / exact Joule loss accepted per stage: half the grid tolerance
# load_point = "midpoint"        # the load at each interval's midpoint state (second order; "end": at t_j, first order)
# switch_nodes = 1               # Gauss nodes of the interval its gearbox factor is averaged over (the midpoint; 2, 4: docs/drive-and-grid.md)

[start]
# P(0) = [0.392, 0, 0.231] as printed (section 6.5); legs 1 and 3 grip, link 5 vertical, the platform level,
# {s_min} m across the 1-3 diagonal from the symmetric stance (knee q2 = {q2:.6f} rad); legs 2 and 4 in the
# air, {hover} m above the surface (the thesis starts the walk with them lifted).
platform_position = {P0}
platform_yaw = 0.0
surface_normal = [0.0, 0.0, 1.0]

[start.grips]
leg1 = {g1}
leg2 = {g2}
leg3 = {g3}
leg4 = {g4}

[[stages]]
name = "I"
kind = "support"
grounded = [1, 3]
t_f = 40.0
platform_target = {PI}   # {s_max} m across the 1-3 diagonal; the body rises to {h_max:.4f} m
grid = "adaptive"    # under the drive: N/2 plans place half of N at the dash's onset (38.57-39.19 s; docs/drive-and-grid.md, *An adaptive onset window*)

[[stages]]
name = "II (l=2)"
kind = "swing"
leg = 2
grounded = [1, 3]
t_f = 60.0
grip_target = {l2}

[[stages]]
name = "II (l=4)"
kind = "swing"
leg = 4
grounded = [1, 2, 3]
t_f = 60.0
grip_target = {l4}

[[stages]]
name = "III (l=1)"
kind = "swing"       # the lift of leg 1 that opens stage III
leg = 1
grounded = [2, 3, 4]
t_f = 60.0
grip_target = {u1}
N = 400              # the lifts converge more slowly in the grid: 1.2 % from 100 to 200, 0.6 % from 200 to 400

[[stages]]
name = "III (l=3)"
kind = "swing"
leg = 3
grounded = [2, 4]
t_f = 60.0
grip_target = {u3}
N = 400              # as III (l=1)

[[stages]]
name = "III (l=2,4)"
kind = "support"
grounded = [2, 4]
t_f = 40.0
platform_target = {PIII}   # back across the 2-4 diagonal to {s_min} m; the body returns to the start height

[[stages]]
name = "IV (l=1)"
kind = "swing"
leg = 1
grounded = [2, 4]
t_f = 60.0
grip_target = {l1}
N = 400              # under the drive: 1.15 % from N/2 at N = 200, 0.17 % at 400 (docs/drive-and-grid.md)

[[stages]]
name = "IV (l=3)"
kind = "swing"
leg = 3
grounded = [1, 2, 4]
t_f = 60.0
grip_target = {l3}
N = 400              # under the drive: 1.15 % from N/2 at N = 200, 0.17 % at 400 (docs/drive-and-grid.md)

[notes]
deviations = [
  "P(I) and P(IV): the thesis moves P 0.39 m along y on legs 1 and 3, then to [0.45, 0.68, 0.231]. Two diagonal grippers leave the platform 2 degrees of freedom and it translates across its diagonal only, up to about 0.16 m from the symmetric stance (SPEC section 3, tests/gait/test_walk_design.py). So stage I moves P across the 1-3 diagonal and stage III across the 2-4 diagonal ({s_min} to {s_max} m, never through the singular symmetric stance): a zig-zag that advances P {dy:.4f} m along y per cycle and ends at the start height (dz = {dz:.1e} m).",
  "P(0) keeps the printed [0.392, 0, 0.231]; {{O}} is not at the first grip A_1 (a stance with P 0.392 m from A_1 does not exist for these link lengths with link 5 vertical). Grips follow from the stance: {g1} and {g3}.",
  "P(I) has z = {h_max:.4f}, not 0.231: the body rises when it moves across its support diagonal (the closure decides; height and tilt are not free). P(IV) has z = 0.231 again.",
  "Cycle time: the thesis's t_a = 260 s counts the two swings of II and of IV and the two lifts of III as simultaneous; here every column of table 6.4 is one stage planned and run after the other (t_f = 40 s support, 60 s legs, table 6.3), so the cycle lasts 40 + 6 x 60 + 40 = 440 s.",
  "Table 6.3's joint windows ([0.85, 0.92] for q2 of leg 3 etc.) are not used: they are written in the thesis's own angle convention and are far too narrow for any move of the platform; each joint's window is the URDF's joint range (table C.1), but for a support stage's two independent joints, kept within their start-to-target range +- closure_margin_rad (the closure's domain, [clearance]).",
  "The thesis's grips and swings are not given as numbers; here legs 2 and 4 land where the 2-4 stance mirrors the 1-3 stance at the end of stage I, and legs 1 and 3 where the next cycle's stage I starts as this one did. A swing keeps its gripper clearance.height_m above the surface at every sample (a constraint of the optimiser, ramped at the grips; no via-point: lift_height sets one only when asked for); legs leave a grip with a lift stage to {lift_to} m above the surface (legs 1 and 3 lift while the platform is high and ride locked while stage III lowers it by {drop:.4f} m, so they rise more than that), link 5 normal at the target (it cannot rise straight up with link 5 vertical: q2 alone sets both reach and height).",
  "Stage III of the thesis lifts legs 1 and 3 together, then moves the platform: here the lifts are the columns III (l=1) and III (l=3), one after the other; legs that still grip help to hold the platform (their holding loss is reported apart).",
]
'''
