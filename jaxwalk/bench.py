"""Benchmarks: `jaxwalk bench dynamics` (and `search`, see search.py).

Timings are medians over repeats, measured side by side in one run with the reference; this
machine is shared and noisy, so ratios matter more than absolute numbers.
"""

from __future__ import annotations

import os
import platform
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from jaxwalk import io
from jaxwalk.dynamics import stance_dynamics
from jaxwalk.robot import load_robot


def _median_time(fn, repeats: int) -> float:
    ts = []
    for _ in range(repeats):
        t = time.perf_counter()
        jax.block_until_ready(fn())
        ts.append(time.perf_counter() - t)
    return float(np.median(ts))


def _states(robot, n, seed=0):
    rng = np.random.default_rng(seed)
    lo, hi = robot.angle_limit.T
    return (
        rng.uniform(lo + 0.05, hi - 0.05, (n, 12)),
        rng.uniform(-2, 2, (n, 12)),
        rng.uniform(-20, 20, (n, 12)),
    )


def time_c_inverse(robot, qpos, qvel, qacc, repeats=5) -> float:
    """Seconds per state of MuJoCo C mj_inverse (one core), constraints off as in the pipeline."""
    m = robot.mj_model
    saved = m.opt.disableflags
    m.opt.disableflags |= mujoco.mjtDisableBit.mjDSBL_CONSTRAINT
    d = mujoco.MjData(m)
    n = len(qpos)

    def run():
        for i in range(n):
            d.qpos[:], d.qvel[:], d.qacc[:] = qpos[i], qvel[i], qacc[i]
            mujoco.mj_inverse(m, d)

    try:
        return _median_time(run, repeats) / n
    finally:
        m.opt.disableflags = saved


def bench_dynamics(
    starts=500, via=48, repeats=5, out="results/bench/dynamics.json", mjx_batch=2400
) -> dict:
    """Time jaxwalk's stance dynamics against mj_inverse (C) and a straight vmap(mjx.inverse)."""
    robot = load_robot("biped12")
    n = starts * via
    q, qd, qdd = _states(robot, n)
    res = {
        "states": n,
        "batch": [starts, via],
        "repeats": repeats,
        "cores": len(os.sched_getaffinity(0)),
        "device": str(jax.devices()[0]),
        "cpu": platform.processor() or platform.machine(),
        "xla_flags": os.environ.get("XLA_FLAGS", ""),
        "versions": {"jax": jax.__version__, "mujoco": mujoco.__version__},
    }
    ref = stance_dynamics(robot, q[:2000], qd[:2000], qdd[:2000])
    c_s = time_c_inverse(
        robot, np.asarray(ref.qpos), np.asarray(ref.qvel), np.asarray(ref.qacc), repeats
    )
    res["c_mj_inverse_us"] = c_s * 1e6
    print(f"MuJoCo C mj_inverse (1 core): {c_s * 1e6:8.2f} us/state")

    for dtype in (jnp.float32, jnp.float64):
        name = jnp.dtype(dtype).name
        with jax.enable_x64(dtype == jnp.float64):
            args = [jnp.asarray(x.reshape(starts, via, 12), dtype) for x in (q, qd, qdd)]

            def scalar(q, qd, qdd):
                o = stance_dynamics(robot, q, qd, qdd)
                return jnp.sum(o.tau**2) + jnp.sum(o.wrench**2)

            fwd = jax.jit(lambda *a: stance_dynamics(robot, *a)[3:6])
            vg = jax.jit(jax.value_and_grad(scalar, argnums=(0, 1, 2)))
            for label, fn in (("forward", fwd), ("value_and_grad", vg)):
                t0 = time.perf_counter()
                jax.block_until_ready(fn(*args))
                compile_s = time.perf_counter() - t0
                per = _median_time(lambda fn=fn, args=args: fn(*args), repeats) / n
                ratio = per * res["cores"] / c_s
                res[f"jaxwalk_{label}_{name}"] = {
                    "us_per_state": per * 1e6,
                    "us_per_state_per_core": per * 1e6 * res["cores"],
                    "ratio_to_c_per_core": ratio,
                    "first_call_s": compile_s,
                }
                print(
                    f"jaxwalk {label:15s} {name}: {per * 1e6:8.2f} us/state "
                    f"({per * 1e6 * res['cores']:.2f} per core, {ratio:.2f}x C), "
                    f"first call {compile_s:.1f} s"
                )

    if mjx_batch:
        res["mjx_straight_float32"] = _bench_mjx(
            robot, q[:mjx_batch], qd[:mjx_batch], qdd[:mjx_batch], repeats, c_s, res["cores"]
        )
    res["target"] = "value_and_grad float32 <= 10x the C forward call per core"
    res["target_met"] = res["jaxwalk_value_and_grad_float32"]["ratio_to_c_per_core"] <= 10
    if out:
        Path(out).parent.mkdir(parents=True, exist_ok=True)
        io.write_json(out, res)
        print(f"wrote {out}")
    return res


def _bench_mjx(robot, q, qd, qdd, repeats, c_s, cores) -> dict:
    """The straight approach for comparison: vmap(mjx.inverse) on whole-model states."""
    from mujoco import mjx

    m = mujoco.MjModel.from_xml_path(str(robot.mjcf_path))
    m.opt.disableflags |= mujoco.mjtDisableBit.mjDSBL_CONSTRAINT
    mx = mjx.put_model(m)
    k = stance_dynamics(robot, q, qd, qdd)
    n = len(q)
    qpos, qvel, qacc = (jnp.asarray(x, jnp.float32) for x in (k.qpos, k.qvel, k.qacc))

    def inv(qpos, qvel, qacc):
        d = mjx.make_data(mx).replace(qpos=qpos, qvel=qvel, qacc=qacc)
        return mjx.inverse(mx, d).qfrc_inverse

    fwd = jax.jit(jax.vmap(inv))
    vg = jax.jit(jax.value_and_grad(lambda *a: jnp.sum(jax.vmap(inv)(*a) ** 2), argnums=(0, 1, 2)))
    out = {"states": n}
    for label, fn in (("forward", fwd), ("value_and_grad", vg)):
        jax.block_until_ready(fn(qpos, qvel, qacc))
        per = _median_time(lambda fn=fn: fn(qpos, qvel, qacc), repeats) / n
        out[label] = {"us_per_state": per * 1e6, "ratio_to_c_per_core": per * cores / c_s}
        print(
            f"vmap(mjx.inverse) {label:15s} float32: {per * 1e6:8.2f} us/state "
            f"({per * cores / c_s:.2f}x C per core; {n} states)"
        )
    return out


def main_dynamics(args) -> int:
    bench_dynamics(starts=args.starts, via=args.via, repeats=args.repeats, out=args.out)
    return 0
