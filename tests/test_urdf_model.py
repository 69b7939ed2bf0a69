"""Arms from a URDF: the Pinocchio regressor model against closed forms, Pinocchio's own
dynamics algorithms, PyBullet's inverse dynamics, Property 2 (dM/dt - 2C skew), and the
PyBullet plant against the model."""

from __future__ import annotations

import numpy as np
import pybullet as pb
import pytest

from common.control.arm_model import PlanarArmModel
from common.control.urdf_model import ArmModelError, UrdfArmModel
from common.world.urdf import URDF_PATH, load_link_params
from common.world.urdf_arm import (
    BUNDLED_ARMS,
    load_arm,
    load_pybullet_body,
    make_sim_arm,
    resolve_urdf,
)

ARMS_3D = ("panda", "iiwa")


@pytest.fixture(scope="module")
def models() -> dict[str, UrdfArmModel]:
    return {name: load_arm({"urdf": name}).model for name in (*ARMS_3D, "planar2dof")}


def random_states(n: int, count: int, seed: int = 3) -> list[tuple[np.ndarray, ...]]:
    rng = np.random.default_rng(seed)
    return [tuple(rng.uniform(-1.5, 1.5, n) for _ in range(4)) for _ in range(count)]


def test_planar_closed_form_equals_pinocchio_of_the_planar_urdf(models) -> None:
    planar = PlanarArmModel(load_link_params())
    urdf = models["planar2dof"]
    assert urdf.n == 2 and urdf.joint_names == ("joint1", "joint2")
    th_c, th_u = np.array(planar.theta()), np.array(urdf.theta())
    for q, qd, a, v in random_states(2, 20):
        lhs = np.array(planar.regressor(list(a), list(qd), list(v), list(q))) @ th_c
        rhs = np.array(urdf.regressor(list(a), list(qd), list(v), list(q))) @ th_u
        np.testing.assert_allclose(lhs, rhs, rtol=0, atol=1e-12)
        np.testing.assert_allclose(planar.mass_matrix(list(q)), urdf.mass_matrix(list(q)),
                                   atol=1e-12)
        np.testing.assert_allclose(planar.coriolis_matrix(list(q), list(qd)),
                                   urdf.coriolis_matrix(list(q), list(qd)), atol=1e-12)
        np.testing.assert_allclose(urdf.gravity(list(q)), [0.0, 0.0], atol=1e-12)
        np.testing.assert_allclose(planar.tip_position(list(q)), urdf.tip_position(list(q)),
                                   atol=1e-12)
        np.testing.assert_allclose(planar.tip_jacobian(list(q)), urdf.tip_jacobian(list(q)),
                                   atol=1e-12)


@pytest.mark.parametrize("name", ARMS_3D)
def test_slotine_li_regressor_equals_m_a_plus_c_v_plus_g(models, name: str) -> None:
    """Y_SL theta == M a + C(q, qd) v + g from crba / computeCoriolisMatrix /
    computeGeneralizedGravity (gravity counted once, v != qd)."""
    m = models[name]
    assert m.n == 7 and m.n_params == 70
    theta = np.array(m.theta())
    for q, qd, a, v in random_states(7, 10):
        y = np.array(m.regressor(list(a), list(qd), list(v), list(q)))
        assert y.shape == (7, 70)
        ref = (np.array(m.mass_matrix(list(q))) @ a
               + np.array(m.coriolis_matrix(list(q), list(qd))) @ v
               + np.array(m.gravity(list(q))))
        np.testing.assert_allclose(y @ theta, ref, rtol=1e-9, atol=1e-9 * np.abs(ref).max())
        assert np.abs(m.gravity(list(q))).max() > 1.0  # gravity is really in there


@pytest.mark.parametrize("name", ARMS_3D)
def test_two_call_regressor_is_the_slotine_li_regressor(models, name: str) -> None:
    """The controller's two-call Y_SL (module doc of urdf_model) entry by entry: with
    v = qd it is Pinocchio's inverse-dynamics regressor Y(q, qd, a); it equals the
    three-call polarization; and for a parameter vector other than the URDF's (the
    controller multiplies by theta_hat) Y_SL theta' is M' a + C'(q, qd) v + g' of the arm
    with those inertias, from crba / computeCoriolisMatrix / computeGeneralizedGravity."""
    import pinocchio as pin

    m = models[name]
    other = m.model.copy()  # every body's parameters changed, physically consistent
    rng = np.random.default_rng(11)
    for i in range(1, other.njoints):
        inertia = other.inertias[i]
        other.inertias[i] = pin.Inertia(inertia.mass * rng.uniform(0.6, 1.4),
                                        inertia.lever * rng.uniform(0.6, 1.4),
                                        inertia.inertia * rng.uniform(0.6, 1.4))
    theta_other = np.concatenate([other.inertias[i].toDynamicParameters()
                                  for i in range(1, other.njoints)])
    data = other.createData()
    for q, qd, a, v in random_states(7, 10, seed=13):
        y = m.regressor_array(a, qd, v, q)
        # the controller's list form (compiled with the engine) gives the same bits
        np.testing.assert_array_equal(m.regressor_lists(list(a), list(qd), list(v),
                                                        list(q)), y)
        scale = np.abs(y).max()
        np.testing.assert_allclose(y, m.regressor_array_three_calls(a, qd, v, q), rtol=0,
                                   atol=1e-12 * scale)
        np.testing.assert_allclose(m.regressor_array(a, qd, qd, q),
                                   pin.computeJointTorqueRegressor(m.model, m.data, q, qd, a),
                                   rtol=0, atol=1e-12 * scale)
        mass = pin.crba(other, data, q)
        mass = np.triu(mass) + np.triu(mass, 1).T
        ref = (mass @ a + pin.computeCoriolisMatrix(other, data, q, qd) @ v
               + pin.computeGeneralizedGravity(other, data, q))
        np.testing.assert_allclose(y @ theta_other, ref, rtol=0, atol=1e-12 * np.abs(ref).max())
        assert np.abs(y @ theta_other - y @ np.array(m.theta())).max() > 1e-3  # it differs


@pytest.mark.parametrize("name", ARMS_3D)
def test_regressor_equals_pybullet_inverse_dynamics(models, name: str) -> None:
    """With v = qd, Y_SL theta is the inverse dynamics M a + C qd + g, which PyBullet
    computes independently from the same file (fingers fixed where the model locks them)."""
    m = models[name]
    client = pb.connect(pb.DIRECT)
    try:
        pb.setGravity(0, 0, -9.81, physicsClientId=client)
        body = load_pybullet_body(client, resolve_urdf(name), m.locked_joints)
        theta = np.array(m.theta())
        for q, qd, a, _ in random_states(7, 10, seed=5):
            tau_pb = np.array(pb.calculateInverseDynamics(body, list(q), list(qd), list(a),
                                                          physicsClientId=client))
            y = np.array(m.regressor(list(a), list(qd), list(qd), list(q)))
            np.testing.assert_allclose(y @ theta, tau_pb, rtol=1e-9,
                                       atol=1e-9 * np.abs(tau_pb).max())
    finally:
        pb.disconnect(client)


@pytest.mark.parametrize("name", (*ARMS_3D, "planar2dof"))
def test_mdot_minus_2c_is_skew(models, name: str) -> None:
    """Property 2 of the paper, dM/dt from central differences along qd."""
    m = models[name]
    h = 1e-6
    for q, qd, _, _ in random_states(m.n, 5, seed=7):
        mdot = (np.array(m.mass_matrix(list(q + h * qd)))
                - np.array(m.mass_matrix(list(q - h * qd)))) / (2 * h)
        n = mdot - 2.0 * np.array(m.coriolis_matrix(list(q), list(qd)))
        assert np.abs(n + n.T).max() < 1e-6 * max(1.0, np.abs(mdot).max())
        assert np.abs(mdot).max() > 1e-3  # not trivially skew


@pytest.mark.parametrize("name", ARMS_3D)
def test_tip_jacobian_is_the_derivative_of_tip_position(models, name: str) -> None:
    m = models[name]
    h = 1e-6
    for q, dq, _, _ in random_states(7, 3, seed=11):
        fd = (np.array(m.tip_position(list(q + h * dq)))
              - np.array(m.tip_position(list(q - h * dq)))) / (2 * h)
        np.testing.assert_allclose(np.array(m.tip_jacobian(list(q))) @ dq, fd, atol=1e-7)


def test_panda_fingers_are_locked_and_their_mass_kept(models) -> None:
    """The finger joints are not driven, but the fingers' mass still weighs on the arm:
    the model's total mass is the file's (every <inertial> mass summed)."""
    import xml.etree.ElementTree as ET

    m = models["panda"]
    assert m.locked_joints == ("panda_finger_joint1", "panda_finger_joint2")
    root = ET.parse(resolve_urdf("panda")).getroot()
    masses = [float(link.find("inertial/mass").get("value")) for link in root.findall("link")
              if link.find("inertial") is not None and link.get("name") != "panda_link0"]
    theta = np.array(m.theta())
    assert theta[0::10].sum() == pytest.approx(sum(masses), rel=1e-12)


@pytest.mark.parametrize("name", ARMS_3D)
def test_pybullet_plant_follows_the_model_without_hidden_damping(name: str) -> None:
    """One torque step: with tau = M a + C qd + g from the model, PyBullet's semi-implicit
    Euler step gives qd(k+1) = qd(k) + a dt (nothing else acts: no damping, no motors)."""
    arm = load_arm({"urdf": name})
    m = arm.model
    rng = np.random.default_rng(2)
    q0 = rng.uniform(-1.0, 1.0, 7)
    sim = make_sim_arm(arm, list(q0), 0.001)
    try:
        for _ in range(3):
            q, qd = (np.array(x) for x in sim.state())
            a = rng.uniform(-2.0, 2.0, 7)
            tau = m.inverse_dynamics(q, qd, a)
            sim.step(list(tau))
            _, qd1 = sim.state()
            np.testing.assert_allclose(qd1, qd + a * 0.001, atol=1e-10)
    finally:
        sim.close()
    sim = make_sim_arm(arm, list(q0), 0.001)  # at rest, let go: it falls by -M^-1 g
    try:
        sim.step([0.0] * 7)
        fall = -np.linalg.solve(np.array(m.mass_matrix(list(q0))), m.gravity(list(q0)))
        np.testing.assert_allclose(sim.state()[1], fall * 0.001, atol=1e-10)
        assert np.abs(fall).max() > 1.0
    finally:
        sim.close()


def test_bundled_arm_names_resolve_offline() -> None:
    for name in BUNDLED_ARMS:
        assert resolve_urdf(name).is_file()
    assert resolve_urdf("planar2dof") == URDF_PATH.resolve()


def test_bad_arms_are_refused_with_one_line_naming_them(tmp_path) -> None:
    with pytest.raises(ArmModelError, match="no-such.urdf"):
        load_arm({"urdf": str(tmp_path / "no-such.urdf")})
    bad = tmp_path / "broken.urdf"
    bad.write_text("<robot><link name='a'>")
    with pytest.raises(ArmModelError, match="broken.urdf: not a readable URDF"):
        load_arm({"urdf": str(bad), "tip_link": "a"})
    with pytest.raises(ArmModelError, match="'panda_joint9' is not a movable joint"):
        load_arm({"urdf": "panda", "joints": ["panda_joint1", "panda_joint9"]})
    with pytest.raises(ArmModelError, match="tip_link 'hand' is not a link"):
        load_arm({"urdf": "panda", "tip_link": "hand"})
    with pytest.raises(ArmModelError, match=r"unknown key\(s\) \['urdf_path'\]"):
        load_arm({"urdf_path": "panda"})
    # an inertia tensor that breaks the triangle inequality: PyBullet zeroes it
    tri = tmp_path / "triangle.urdf"
    tri.write_text(URDF_PATH.read_text().replace(
        'ixx="0.000267" ixy="0" ixz="0" iyy="0.007633"',
        'ixx="0.000267" ixy="0" ixz="0" iyy="0.000267"'))
    with pytest.raises(ArmModelError, match="triangle.urdf: PyBullet simulates other dynamics"):
        load_arm({"urdf": str(tri), "tip_link": "tip"})


def test_a_subset_of_joints_locks_the_others() -> None:
    arm = load_arm({"urdf": "iiwa", "joints": ["lbr_iiwa_joint_2", "lbr_iiwa_joint_4"]})
    m = arm.model
    assert m.n == 2 and m.joint_names == ("lbr_iiwa_joint_2", "lbr_iiwa_joint_4")
    full = load_arm({"urdf": "iiwa"}).model
    q = [0.0, 0.3, 0.0, -0.8, 0.0, 0.0, 0.0]
    # the locked joints at zero: the reduced model's gravity is the full one's at those q
    np.testing.assert_allclose(m.gravity([0.3, -0.8]), np.array(full.gravity(q))[[1, 3]],
                               atol=1e-12)
    assert arm.pybullet_joints == (1, 3)


def test_load_arm_model_gives_the_right_model() -> None:
    from common.world.urdf_arm import load_arm_model

    planar = load_arm_model(None)
    assert isinstance(planar, PlanarArmModel) and planar.n == 2 and planar.n_params == 3
    panda = load_arm_model({"urdf": "panda"})
    assert isinstance(panda, UrdfArmModel) and panda.n == 7
    assert panda.joint_names[-1] == "panda_joint7"


def test_a_scenario_with_an_arm_pickles() -> None:
    """A scenario goes to worker processes whole (the model is rebuilt from its file)."""
    import pickle

    from common.scenario import load_scenario

    sc = load_scenario("panda-free")
    back = pickle.loads(pickle.dumps(sc))
    q = [0.1, -0.2, 0.3, -1.5, 0.0, 1.0, 0.2]
    assert back.arm_model.theta() == sc.arm_model.theta()
    assert back.arm_model.gravity(q) == sc.arm_model.gravity(q)
