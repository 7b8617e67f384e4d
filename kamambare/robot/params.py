"""Physical parameters of the Kamambaré robot, its motors, gearbox and battery.

Every number carries its source.  Units are SI.  *Motor side* quantities refer
to the rotor shaft (θ_m, θ̇_m, τ_m); *joint side* quantities to the joint after
the gearbox (θ, τ).  The thesis's gear factor ``r`` is joint/motor:
θ = r θ_m with r < 1, so a load torque τ on the joint is felt as r τ on the
rotor (eq. 5.6).

Sources
-------
* Thesis tables 2.2 (lengths) and 6.2 (masses, moments of inertia).
* Table D.1 (Mabuchi RS-540, 12 V), appendix E (Tamiya 70103 gearbox),
  appendix F (BT-12M14AC sealed battery).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

RPM = 2.0 * math.pi / 60.0  # rad/s per rpm


@dataclass(frozen=True)
class LegGeometry:
    """Lengths of the leg and platform [m] (table 2.2).

    L1: |P E_l|, platform centre to the leg's vertex E_l.
    L2: link 2, E_l–D_l.  L3: link 3, D_l–C_l.  L4: link 4, C_l–B_l.
    L5: link 5 (gripper), B_l–A_l.  L̄4 = L4 + L5 (eq. 2.20).
    """

    L1: float = 0.3
    L2: float = 0.1
    L3: float = 0.3
    L4: float = 0.2
    L5: float = 0.2

    @property
    def L4bar(self) -> float:
        return self.L4 + self.L5


@dataclass(frozen=True)
class BodyInertia:
    """Mass [kg] and the single moment of inertia [kg m²] of table 6.2."""

    mass: float
    moment: float


@dataclass(frozen=True)
class RobotMasses:
    """Table 6.2.  Masses are concentrated at each body's centre (ch. 4).

    How the single moment of table 6.2 becomes a 3x3 tensor (about the
    centre of mass, in the body's frame) is decided in the xacro file:

    * platform: a thin square plate, so the given value is I_zz (about the
      normal, the axis of fig. 4.1) and I_xx = I_yy = I_zz / 2
      (perpendicular-axis theorem);
    * links 2..5: the table's numbers fit no uniform rod or tube of the
      printed length and mass (a 0.3 m, 0.25 kg rod has 187.5e-5 about its
      transverse axis, the table says 130.83e-5), so no shape can be
      recovered; the value is used as an isotropic tensor I·1₃.
    """

    platform: BodyInertia = BodyInertia(5.25, 2932.45e-5)
    link2: BodyInertia = BodyInertia(0.06, 1.625e-5)
    link3: BodyInertia = BodyInertia(0.25, 130.83e-5)
    link4: BodyInertia = BodyInertia(0.2, 17.6e-5)
    link5: BodyInertia = BodyInertia(0.25, 1.25e-5)
    platform_side: float = 0.42  # [m], square plate 0.42 x 0.42

    @property
    def leg_mass(self) -> float:
        return self.link2.mass + self.link3.mass + self.link4.mass + self.link5.mass

    @property
    def total_mass(self) -> float:
        return self.platform.mass + 4 * self.leg_mass


@dataclass(frozen=True)
class MotorParams:
    """Mabuchi RS-540 12 V DC motor (table D.1), armature inductance neglected.

    Attributes (all motor side):
        R_a: armature resistance [Ω].  12 V / 42 A stall current = 0.2857 Ω.
        K_m, K_b: torque constant [N m/A] and back-EMF constant [V s/rad],
            one number: in SI an ideal DC motor has K_b = K_m (the rotor's
            electrical power K_b θ̇_m i_a is its mechanical power K_m i_a θ̇_m),
            and with K_b ≠ K_m the energy balance of a plan cannot close.
            From the no-load point of table D.1 (12 V, 16 800 rpm = 1759.3
            rad/s, 1 A): K_b = (12 V − R_a · 1 A) / 1759.3 rad/s
            = 11.714 / 1759.3 = 6.659e-3 V s/rad.  The table's K_m = 6.6 mN m/A
            is the same number to its two printed digits, and the stall point
            gives 278.8 mN m / 42 A = 6.638e-3 (0.3 % off).  The table's
            K_b = 1400 rpm/V is 16 800 rpm / 12 V, which forgets the armature
            drop R_a i_0: it would give 6.821e-3 (2.4 % high; docs/errata.md).
        B_m: viscous friction [N m s/rad] from the no-load point: the no-load
            current 1 A gives K_m · 1 A = B_m · 1759.3 rad/s, B_m = 3.785e-6
            (so at no load 12 W = R_a i_0² + B_m ω_0², exactly).
        J_m: rotor inertia plus the gearbox's input stage [kg m²].  Not given
            in the thesis.  Estimate: the RS-540 armature is an iron stack of
            about 23.5 mm diameter and 25 mm length, some 60 g, so
            ½ m r² ≈ 4.1e-6 kg m²; commutator, shaft and the gearbox's first
            gear pair reflected to the rotor add a few 1e-7.  We take
            5.0e-6 kg m².  It decides whether the thesis's fixed-point loop
            contracts (see ``kamambare.optimise.fixed_point``); scenarios may set it.
        V_max: supply voltage bound [V] (nominal 12 V, table 6.3).
        no_load_speed: 16 800 rpm in rad/s.  stall_torque: 278.8 mN m.
        mass: 0.153 kg (not added to the links: table 6.2's masses are the
            links' own and the thesis's dynamics uses only those).
    """

    R_a: float = 12.0 / 42.0
    K_m: float = (12.0 - 12.0 / 42.0 * 1.0) / (16800.0 * RPM)
    K_b: float = (12.0 - 12.0 / 42.0 * 1.0) / (16800.0 * RPM)
    B_m: float = (12.0 - 12.0 / 42.0 * 1.0) / (16800.0 * RPM) * 1.0 / (16800.0 * RPM)
    J_m: float = 5.0e-6
    V_max: float = 12.0
    no_load_speed: float = 16800.0 * RPM
    no_load_current: float = 1.0
    stall_torque: float = 278.8e-3
    stall_current: float = 42.0
    efficiency: float = 0.71
    mass: float = 0.153


#: Reductions offered by the Tamiya 70103 universal gearbox (appendix E).
TAMIYA_70103_RATIOS: tuple[int, ...] = (101, 269, 719)


@dataclass(frozen=True)
class Gearbox:
    """A gear reduction n:1; the thesis's r = 1/n (joint/motor, r < 1).

    Which of the 70103's ratios the robot uses is not stated.  Holding the
    platform decides it: at the support stance the D joints (q2) of the two
    gripping legs carry about half the robot's weight, 8.29 kg · 9.81 / 2 ≈
    40.7 N, at a lever of L3 cos q2 + ... ≈ 0.25 m, about 10 N m at the joint
    (a hand estimate; SPEC §8 has the torques measured under each load path).  At 3.5 A
    a motor gives K_m · 3.5 = 23.1 mN m, so 101:1 → 2.3 N m and 269:1 →
    6.2 N m cannot hold it; 719:1 → 16.6 N m can.  We take 719:1.
    """

    ratio: float = 719.0

    @property
    def r(self) -> float:
        """Joint/motor factor r = 1/ratio (θ = r θ_m)."""
        return 1.0 / self.ratio


@dataclass(frozen=True)
class Battery:
    """Sealed lead-acid 12 V, 14 Ah at the 20-hour rate (appendix F)."""

    voltage: float = 12.0
    capacity_Ah: float = 14.0
    internal_resistance: float = 17.5e-3

    @property
    def capacity_C(self) -> float:
        return self.capacity_Ah * 3600.0


@dataclass(frozen=True)
class GripperEstimate:
    """The wrench a gripper can pass to the surface: an *estimate* (the thesis gives none).

    The thesis says only that "at the end of each leg there is a gripper driven by a
    fifth electric motor" (ch. 2, citing Bernardi and Da Cruz 2007).  Assumed here,
    each a documented guess a user can override in ``[contact]``:

    * the gripper's motor and gearbox are the joints' own (RS-540, K_m = 6.6 mN m/A,
      through the 719:1 Tamiya train), held at ``holding_current`` = 3.5 A (the
      support-stage current limit of table 6.3) with a gear efficiency
      ``gear_efficiency`` = 0.5 (a 719:1 plastic spur train; SPEC §8 notes friction up
      to 25 % of a joint's torque): claw torque K_m · I · 719 · η ≈ 8.3 N m;
    * the claw's jaws close through a lever ``jaw_lever`` = 0.05 m (a quarter of
      link 5, L5 = 0.2 m): clamping force F_c = 8.3 / 0.05 ≈ 166 N per jaw;
    * two jaws; friction coefficient μ = 0.3 at the pads (hard plastic / metal on a
      rough surface; a conservative value);
    * pads ``pad_length`` = 0.04 m long (in the bending direction) and
      ``pad_radius`` = 0.01 m (for torsion).  (0.03 m gives 4.98 N m, and the default
      walk's swing II (l=2) needs 5.01 N m at its end — two grips hold the platform
      against leg 2's reach, and only bending at the grips resists a moment about
      the line A1–A3: the 40 mm jaw is the estimate's choice within its uncertainty,
      and the README says how much the bending bound moves the cycle's loss.)

    The bounds that follow (``bounds()``), per gripper, on the wrench the surface
    exerts on link 5 at A:
      normal pull  ≤ 2 μ F_c       (the jaws hold by friction against being pulled out)
      normal push  ≤ 2 m_robot g   (a design margin: the surface takes a push, the
                                    claw's structure is assumed good for twice the weight)
      tangential   ≤ μ (2 F_c + push)  per tangent axis (a linearised friction pyramid:
                                    clamping plus the push add normal pressure)
      bending      ≤ F_c · pad_length  (the jaws' clamping couple over the pad, each axis)
      torsion      ≤ 2 μ F_c · pad_radius
    """

    holding_current: float = 3.5  # [A]
    gear_efficiency: float = 0.5
    jaw_lever: float = 0.05  # [m]
    mu: float = 0.3
    pad_length: float = 0.04  # [m]
    pad_radius: float = 0.01  # [m]
    robot_mass: float = 8.29  # [kg], table 6.2 (platform + 4 legs)

    def clamping_force(self, motor: "MotorParams" = MotorParams(), ratio: float = 719.0) -> float:
        """F_c [N] per jaw: K_m I n η / jaw_lever."""
        return motor.K_m * self.holding_current * ratio * self.gear_efficiency / self.jaw_lever

    def bounds(self, motor: "MotorParams" = MotorParams(), ratio: float = 719.0, g: float = 9.81) -> dict:
        """The ``[contact]`` defaults: mu, normal_pull_N, normal_push_N, clamp_N (the
        normal pressure the friction pyramid counts on), bending_Nm, torsion_Nm."""
        Fc = self.clamping_force(motor, ratio)
        return {
            "mu": self.mu,
            "normal_pull_N": 2.0 * self.mu * Fc,
            "normal_push_N": 2.0 * self.robot_mass * g,
            "clamp_N": 2.0 * Fc,
            "bending_Nm": Fc * self.pad_length,
            "torsion_Nm": 2.0 * self.mu * Fc * self.pad_radius,
        }


GRIPPER = GripperEstimate()


@dataclass(frozen=True)
class RobotParams:
    """Everything physical about the robot in one immutable bundle."""

    geometry: LegGeometry = field(default_factory=LegGeometry)
    masses: RobotMasses = field(default_factory=RobotMasses)
    motor: MotorParams = field(default_factory=MotorParams)
    gearbox: Gearbox = field(default_factory=Gearbox)
    battery: Battery = field(default_factory=Battery)

    def with_motor(self, **changes: float) -> "RobotParams":
        return replace(self, motor=replace(self.motor, **changes))


DEFAULT = RobotParams()

#: Leg numbering: consecutive around the platform, so 1&3 and 2&4 are the
#: diagonal pairs.  The angle of E_l about the platform normal, measured from
#: the platform's x axis [rad]: legs on the square's vertices (the diagonals).
LEG_ANGLES: dict[int, float] = {
    1: -math.pi / 4,
    2: math.pi / 4,
    3: 3 * math.pi / 4,
    4: -3 * math.pi / 4,
}
LEGS: tuple[int, ...] = (1, 2, 3, 4)
JOINTS_PER_LEG = 4


def joint_name(leg: int, i: int) -> str:
    """URDF name of joint q_i of leg l: ``leg{l}_q{i}``."""
    return f"leg{leg}_q{i}"
