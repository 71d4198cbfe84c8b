"""Initial guesses: IK puts both soles on their footprints (checked with MuJoCo C)."""

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from jaxwalk import guess
from jaxwalk import problem as P
from jaxwalk.config import CaseConfig
from jaxwalk.kinematics import stance_kinematics


@pytest.fixture(scope="module")
def prob(biped):
    return P.make_problem(biped, CaseConfig(name="g", n_ctrl=8, n_via=16))


def test_ik_places_both_soles_on_their_footprints(prob):
    q0, pos, rpy, n_ok = jax.jit(lambda k: guess.start_configurations(prob, k, 6, jnp.float64))(
        jax.random.PRNGKey(1)
    )
    assert int(n_ok) >= 6
    m = prob.robot.mj_model
    d = mujoco.MjData(m)
    z = np.zeros_like(q0)
    k = stance_kinematics(prob.robot, q0, z, z, "left")
    site = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, "right_sole")
    lo, hi = prob.angle_limit.T
    for i in range(6):
        d.qpos[:] = k.qpos[i]
        mujoco.mj_kinematics(m, d)
        np.testing.assert_allclose(d.site_xpos[site], prob.start, atol=1e-5)
        np.testing.assert_allclose(d.site_xmat[site].reshape(3, 3), np.eye(3), atol=1e-5)
        np.testing.assert_allclose(d.qpos[:3], pos[i], atol=1e-5)  # the pelvis where it was asked
        assert np.all(q0[i] >= lo - 1e-9) and np.all(q0[i] <= hi + 1e-9)


def test_arc_guess_clears_the_floor_better_than_the_line(prob):
    from jaxwalk.search import initial_guesses  # the search's own programs

    key = jax.random.PRNGKey(2)
    violations = jax.jit(P.violations)  # the problem an argument: one program for both
    viol = {}
    for strategy in ("line", "arc"):
        ctrl, _ = initial_guesses(prob, key, 6, strategy, "float64")
        assert ctrl.shape == (6, 12, prob.n_ctrl)
        v = violations(prob, ctrl)
        viol[strategy] = np.asarray(v["floor"])
        # both guesses are periodic and start on the footprint
        assert float(jnp.max(v["swing_position"])) < 1e-3
    c = prob.case.constraints
    assert np.all(viol["line"] > 0.9 * c.floor_clearance)  # the line drags the foot along the floor
    assert np.median(viol["arc"]) < 0.5 * np.median(viol["line"])
