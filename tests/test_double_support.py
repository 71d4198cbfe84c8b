"""The planned double support: both soles on their footprints, the contact wrench split
between them, re-checked with MuJoCo C (mj_inverse with both feet's Jacobians)."""

from pathlib import Path

import mujoco
import numpy as np
import pytest

from jaxwalk import double_support as ds
from jaxwalk import io
from jaxwalk.config import Constraints, Solver

# copies of results/startstop/paper_{start,stop}/best.npz as at commit 13af3a8: the start and stop
# steps of the paper gait's start 106 (the committed results have been rerun since)
CASES = Path(__file__).resolve().parent / "data" / "cases"


@pytest.fixture(scope="module")
def shifts(biped):
    start = io.read_npz(CASES / "paper_start" / "best.npz")
    stop = io.read_npz(CASES / "paper_stop" / "best.npz")
    return start, stop, ds.for_walk(biped, start, stop, 1.0)


def test_the_weight_shifts_join_standing_to_the_start_and_stop_steps(biped, shifts):
    start, stop, (before, after) = shifts
    # the phases end (begin) exactly in the start (stop) step's pose, at rest
    np.testing.assert_allclose(before.qpos[-1], start["qpos"][0], atol=1e-10)
    np.testing.assert_allclose(after.qpos[0], stop["qpos"][-1], atol=1e-10)
    for w in (before, after):
        for end in (0, -1):
            assert not w.qvel[end].any() and not w.qacc[end].any()
    # standing: the COM over the midpoint of the soles, both soles carrying load
    m, d = biped.mj_model, mujoco.MjData(biped.mj_model)
    for w, end in ((before, 0), (after, -1)):
        d.qpos[:] = w.qpos[end]
        mujoco.mj_kinematics(m, d)
        mid = 0.5 * (ds._sole(m, d, biped, "left")[0] + ds._sole(m, d, biped, "right")[0])
        np.testing.assert_allclose(w.com[end][:2], mid[:2], atol=1e-9)
        assert 0.2 < w.share[end] < 0.8
    # the right foot is unloaded where it lifts (before) and loaded from zero (after)
    assert abs(before.share[-1]) < 1e-9 and abs(after.share[0]) < 1e-9
    assert 0.0 < before.cost < 10.0 and 0.0 < after.cost < 10.0


def test_the_split_satisfies_mj_inverse_with_both_feet_and_every_contact_limit(biped, shifts):
    *_, (before, after) = shifts
    for w in (before, after):
        c = ds.check(biped, w)
        assert c["dynamics_residual"] < 1e-8  # N, N m
        assert c["sole_pose_error"] < 1e-9
        for key in ("unilateral", "friction", "torque_limit", "speed_limit"):
            assert c[f"{key}_excess"] < 1e-8, key
        # the CoP to the steps' own rule: where the shift meets the start step, state and
        # wrench are that step's (its CoP at t = 0 sits 0.8 um outside the margin rectangle,
        # within its certificate); everywhere else the split keeps it inside
        assert c["cop_excess"] <= Solver().tol


def test_the_check_catches_a_wrong_split_and_a_foot_that_moves(biped, shifts):
    """Moving load from one foot to the other keeps the totals but breaks the joint-torque
    rows; a drifting foot breaks the footprint test."""
    import dataclasses

    *_, (before, _) = shifts
    wrench = before.wrench.copy()
    wrench[:, 0, 2] += 20.0  # 20 N more on the left sole, 20 N less on the right
    wrench[:, 1, 2] -= 20.0
    bad = ds.check(biped, dataclasses.replace(before, wrench=wrench))
    assert bad["dynamics_residual"] > 1.0
    qpos = before.qpos.copy()
    qpos[:, biped.leg_qpos[0]] += np.linspace(0.0, 0.01, len(qpos))  # the left foot wanders
    assert ds.check(biped, dataclasses.replace(before, qpos=qpos))["sole_pose_error"] > 1e-3


def test_a_split_that_cannot_exist_is_refused(biped, shifts):
    """With friction 0.01 the feet cannot hold the sideways acceleration of the shift."""
    start, stop, _ = shifts
    with pytest.raises(ValueError, match="no contact wrench split"):
        ds.for_walk(biped, start, stop, 0.3, Constraints(friction=0.01))
