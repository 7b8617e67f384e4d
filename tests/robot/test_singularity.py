"""Singularities of ch. 3 (figs. 3.2–3.9) and the distance-to-singularity measures."""

import math

import numpy as np
import pytest

from kamambare.errors import InputError
from kamambare.robot.jacobians import leg_jacobian, omega_F, platform_Jx1, thesis_Jq_leg_det, upsilon
from kamambare.robot.kinematics import euler_zyz_angles, platform_fk, rot_z
from kamambare.robot.params import DEFAULT
from kamambare.robot.singularity import (
    classify_leg,
    classify_platform,
    leg_singularity_measure,
    measure,
    platform_Jq_measure,
)

G = DEFAULT.geometry


def _stance(theta_by_leg, A=np.zeros(3)):
    """Platform rotation from the first leg (horizontal when θ2 + θ3 = 0)."""
    leg = min(theta_by_leg)
    th = np.asarray(theta_by_leg[leg], float)
    q = np.array([th[0], th[1], th[2] - math.pi / 2, th[3]])
    return platform_fk(leg, q, A)[1]


# ------------------------------------------------------------------ platform, figs. 3.2–3.4
def test_fig_3_2_theta2_zero_is_an_inverse_singularity():
    th = {1: np.array([0.0, 0.0, 0.0, 0.0]), 3: np.array([0.0, 0.0, 0.0, math.pi])}
    R = _stance(th)
    s = classify_platform(th, R)
    assert s.kind == "inverse" and s.legs_inverse == (1, 3)
    assert s.det_Jq == pytest.approx(0.0, abs=1e-15)


@pytest.mark.parametrize("t2", [0.4, 1.0, -0.7])
def test_fig_3_3_E_C_B_aligned_vertically_eq_3_23(t2):
    r = G.L3 / G.L2
    c3 = abs(math.sin(t2)) / math.sqrt(r * r + 2 * r * math.cos(t2) + 1)  # (3.23)
    roots = [t for a in (math.acos(c3), math.acos(-c3)) for t in (a, -a)
             if abs(math.cos(t2 + t) * G.L2 + math.cos(t) * G.L3) < 1e-12]
    assert roots, "(3.23) gives the cos θ3 of the singular configurations"
    for t3 in roots:
        th = np.array([0.2, t2, t3, 0.3])
        assert thesis_Jq_leg_det(th) == pytest.approx(0.0, abs=1e-14)
        s = classify_platform({1: th}, np.eye(3))
        assert s.kind == "inverse"


def test_fig_3_4_horizontal_platform_is_an_euler_direct_singularity_only():
    th = {1: np.array([0.0, 0.5, -0.5, 0.0]), 3: np.array([0.0, 0.5, -0.5, math.pi])}
    R = _stance(th)
    assert euler_zyz_angles(R)[0][1] in (0.0, math.pi)  # θ_P = 0 or π
    assert classify_platform(th, R, rates="twist").kind == "regular"
    s = classify_platform(th, R, rates="euler")
    assert s.kind == "direct" and s.euler_singular


def test_combined_singularity():
    th = {1: np.array([0.0, 0.0, 0.0, 0.0]), 3: np.array([0.0, 0.5, -0.5, math.pi])}
    s = classify_platform(th, _stance(th), rates="euler")
    assert s.kind == "combined" and s.legs_inverse == (1,)


def test_two_legs_Jx1_is_always_singular_det_Omega_difference_is_zero():
    """§3.2.2: 'singular when det(Ω_Fj − Ω_Fk) = 0' holds at every configuration:
    a 3x3 skew matrix has zero determinant (rotation about E_j E_k is free)."""
    rng = np.random.default_rng(0)
    for _ in range(20):
        R = rot_z(rng.uniform(-3, 3)) @ np.linalg.qr(rng.normal(size=(3, 3)))[0]
        R *= np.sign(np.linalg.det(R))
        for j, k in ((1, 3), (2, 4), (1, 2)):
            D = omega_F(upsilon(j, R)) - omega_F(upsilon(k, R))
            assert abs(np.linalg.det(D)) < 1e-15
            s = np.linalg.svd(platform_Jx1([j, k], R), compute_uv=False)
            assert s[-1] < 1e-12 and s[-2] > 1e-3  # rank exactly 5


def test_regular_platform_configuration_and_three_legs():
    th = {1: np.array([0.3, 0.5, -0.6, 0.1]), 3: np.array([-0.2, 0.6, -0.5, 2.9])}
    R = _stance(th)
    assert classify_platform(th, R).kind == "regular"
    th[2] = np.array([0.1, 0.55, -0.55, 1.5])
    s = classify_platform(th, R)
    assert s.kind == "regular" and s.rank_Jx == 6


# ------------------------------------------------------------------ leg in the air, figs. 3.5–3.9
def test_fig_3_6_is_an_interior_singularity_eq_3_34():
    s = classify_leg(np.array([0.0, -1.274, -math.pi / 4, 0.0]))
    assert abs(s.radial) < 5e-4 and s.sigma_min < 1e-3
    exact = _radial_root(-math.pi / 4, negative=True)
    assert classify_leg(np.array([0.0, exact, -math.pi / 4, 0.0])).kind == "interior"


def _radial_root(q3, negative):
    # (3.36) with the root selection: the θ2 that zeroes c23 L̄4 + c2 L3 + L2
    a, b = math.cos(q3) * G.L4bar + G.L3, -math.sin(q3) * G.L4bar
    k = a * a + b * b
    cands = []
    for sg in (1, -1):
        s2 = (-G.L2 * b + sg * a * math.sqrt(k - G.L2**2)) / k
        for t in (math.asin(s2), math.pi - math.asin(s2)):
            if abs(math.cos(q3 + t) * G.L4bar + math.cos(t) * G.L3 + G.L2) < 1e-12:
                cands.append(math.remainder(t, 2 * math.pi))
    return min(c for c in cands if (c < 0) == negative)


def test_fig_3_5_caption_needs_theta3_plus_pi_over_4():
    """Fig. 3.5 prints θ2 = 1.274, θ3 = -π/4: regular.  Its mirror of fig. 3.6 is θ3 = +π/4."""
    printed = classify_leg(np.array([0.0, 1.274, -math.pi / 4, 0.0]))
    assert printed.kind == "regular" and printed.sigma_min > 0.05
    mirrored = classify_leg(np.array([0.0, 1.274, math.pi / 4, 0.0]))
    assert abs(mirrored.radial) < 5e-4
    exact = _radial_root(math.pi / 4, negative=False)
    assert exact == pytest.approx(1.274, abs=1e-3)


@pytest.mark.parametrize("q", [[0.0, -math.pi / 2, 0.0, 0.0],   # fig. 3.7
                               [math.pi / 2, 0.0, 0.0, 0.0],    # fig. 3.8
                               [math.pi, 0.0, 0.0, 0.0]])       # fig. 3.9
def test_figs_3_7_to_3_9_are_boundary_singularities(q):
    s = classify_leg(np.array(q))
    assert s.kind == "boundary" and s.sigma_min < 1e-12


def test_eq_3_35_printed_condition_is_not_the_boundary_singularity():
    """At q3 = 0 (stretched, det J_A = 0) the printed (3.35) is not zero."""
    q = np.array([0.3, 0.5, 0.0, 0.0])
    assert abs(np.linalg.det(leg_jacobian(q)[:3, :3])) < 1e-15
    c23, s23, s2, s1, c1, c2 = (math.cos(0.5), math.sin(0.5), math.sin(0.5), math.sin(0.3),
                                math.cos(0.3), math.cos(0.5))
    printed = (-s23 * G.L4bar - s2 * G.L3) * c23 - (s1 + c1) * (c23 * G.L4bar + c2 * G.L3) * s23
    assert abs(printed) > 0.1


# ------------------------------------------------------------------ measures along a trajectory
def test_leg_measure_is_vectorised_and_falls_to_zero_at_the_singularity():
    exact = _radial_root(-math.pi / 4, negative=True)
    t = np.linspace(0, 1, 51)
    q = np.stack([np.zeros_like(t), -0.3 + t * (exact + 0.3), np.full_like(t, -math.pi / 4), np.zeros_like(t)], 1)
    m = leg_singularity_measure(q)
    assert m.sigma_min.shape == (51,) and m.condition.shape == (51,)
    assert m.sigma_min[-1] < 1e-12 and m.sigma_min[0] > 0.05
    assert m.condition[-1] > 1e10
    for k in (0, 25, 50):
        np.testing.assert_allclose(m.sigma_min[k], np.linalg.svd(leg_jacobian(q[k])[:3, :3])[1][-1], atol=1e-15)


def test_platform_Jq_measure_vectorised():
    rng = np.random.default_rng(2)
    th = rng.uniform(-2, 2, (30, 2, 4))
    th[5, 1, 1] = 0.0  # θ2 = 0: inverse singularity of that leg
    m = platform_Jq_measure(th)
    assert m.sigma_min.shape == (30, 2)
    assert m.sigma_min[5, 1] < 1e-15
    assert np.isinf(m.condition[5, 1]) or m.condition[5, 1] > 1e14


def test_measure_rejects_bad_input():
    with pytest.raises(InputError):
        measure(np.zeros(3))
    with pytest.raises(InputError):
        leg_singularity_measure(np.zeros((3, 3)))
    with pytest.raises(InputError):
        classify_platform({}, np.eye(3))
