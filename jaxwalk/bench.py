"""Benchmarks: `jaxwalk bench dynamics` (and `search`, see search.py).

Timings are medians over repeats, measured side by side in one run with the reference; this
machine is shared and noisy, so ratios matter more than absolute numbers.
"""

from __future__ import annotations

import functools
import json
import os
import platform
import re
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from jaxwalk import io
from jaxwalk.dynamics import stance_dynamics
from jaxwalk.io import InputError
from jaxwalk.robot import load_robot
from jaxwalk.runtime import usable_cores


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
        "cores": usable_cores(),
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


# ---------------------------------------- peers: the same starts and NLP for outside solvers


def start_indices(starts) -> list[int]:
    """Start indices from K (the first K starts) or an explicit list of indices."""
    if isinstance(starts, int):
        return list(range(starts))
    return sorted({int(i) for i in starts})


def peer_starts(config: str, starts):
    """The problem of the sweep file's first case and the initial guesses (float64, the
    search's own: start i is the same in any batch) of `starts`: the first K (an int) or the
    listed start indices (in `start_indices` order)."""
    import dataclasses

    from jaxwalk.config import load_sweep
    from jaxwalk.search import initial_guesses, prepare

    index = start_indices(starts)
    n = index[-1] + 1
    case = dataclasses.replace(load_sweep(config)[0], n_starts=n, name="peers")
    problem = prepare(case, config)
    ctrl, _ = initial_guesses(problem, jax.random.PRNGKey(case.seed), n, case.init, "float64")
    return problem, np.asarray(problem.x_of(ctrl))[index]


POLISH = "ipopt-from-jaxwalk"
"""The peer that starts IPOPT at jaxwalk's final point and multipliers of each start: a local
minimum that IPOPT accepts stops it at once; a point that is not one, IPOPT lowers."""


WARM = "jaxwalk-from-"
"""jaxwalk-from-<peer>: jaxwalk's batched solver warm-started at the peer's final point of each
start, with the multipliers that come closest to certifying it (`certify.certify_kkt_point`:
the peer's own or least squares) and the first penalty WARM_PENALTY: does jaxwalk keep the
peer's minimum, and certify it?"""

WARM_PENALTY = 1e3
"""The first penalty of a warm start at another solver's point: large, so that the first inner
problems stay next to that point (with it, all 8 of SLSQP's points of the paper case certified
after 6-20 linearisations, results/bench/peers)."""


def check_polish_inputs(folder: Path, starts, solvers) -> None:
    """Refuse ipopt-from-jaxwalk (jaxwalk-from-<peer>) where jaxwalk's (the peer's) points of
    the starts are neither in `folder` nor solved before it in the same run (InputError naming
    the first missing file)."""
    solvers = list(solvers)
    for k, s in enumerate(solvers):
        source = "jaxwalk" if s == POLISH else s[len(WARM) :] if s.startswith(WARM) else None
        if source is None or source in solvers[:k]:
            continue
        missing = [
            i for i in start_indices(starts) if not (Path(folder) / f"{source}_{i}.npz").is_file()
        ]
        if missing:
            raise InputError(
                f"{Path(folder) / f'{source}_{missing[0]}.npz'}: missing; --solvers {s} starts "
                f"from {source}'s final points (put {source} before it in --solvers)"
            )


def _solve_peer(
    problem, x, solver: str, path: Path, max_time: float, hessian: str, options: dict
) -> None:
    """One start by an outside solver, written to path (atomically) when it finishes;
    `options`: further IPOPT options by name (the IPOPT peers only)."""
    from jaxwalk import peers

    if solver == "ipopt":
        r = peers.ipopt(problem, x, max_time=max_time, hessian=hessian, options=options)
    elif solver == POLISH:  # IPOPT from jaxwalk's final point of the same start
        i = int(path.stem.rsplit("_", 1)[1])
        own = io.read_npz(path.parent / f"jaxwalk_{i}.npz")
        r = peers.ipopt(
            problem, own["x"], max_time=max_time, hessian=hessian, options=options,
            multipliers=(own["lam_eq"], own["lam_in"]),
        )  # fmt: skip
    else:
        r = peers.slsqp(problem, x, max_time=max_time)
    print(f"  {path.stem}: {r.status}, {r.iterations} iterations, {r.time_s:.0f} s", flush=True)
    io.write_npz(
        path,
        x=r.x,
        lam_eq=r.lam_eq if r.lam_eq is not None else np.zeros(0),
        lam_in=r.lam_in if r.lam_in is not None else np.zeros(0),
        has_multipliers=r.lam_eq is not None,
        iterations=r.iterations,
        time_s=r.time_s,
        status=r.status,
        max_time=max_time,
        hessian=hessian if solver != "slsqp" else "",
        ipopt_options=json.dumps(options if solver != "slsqp" else {}, sort_keys=True),
    )


_WORKER = {}


def _worker_init(config: str, starts, hessian: bool) -> None:
    """A peer worker process: JAX set up as the command line does, the problem built and its
    functions compiled (from the persistent cache) once per process."""
    from jaxwalk import peers
    from jaxwalk.runtime import setup_jax

    setup_jax(x64=True)
    problem, x0 = peer_starts(config, starts)
    peers.compile_functions(problem, x0[0], hessian=hessian)
    _WORKER.update(problem=problem, x0=x0)


def _worker_solve(
    k: int, solver: str, path: str, max_time: float, hessian: str, options: dict
) -> None:
    _solve_peer(
        _WORKER["problem"], _WORKER["x0"][k], solver, Path(path), max_time, hessian, options
    )


def run_peer(
    problem, x0, solver: str, folder: Path, max_time: float, *,
    hessian: str = "limited-memory", jobs: int = 1, config: str = "", starts=0,
    options: dict | None = None,
) -> None:  # fmt: skip
    """Solve every start with an outside solver; each result is written to
    folder/<solver>_<i>.npz as it finishes (i: the start's index, x0[k] the guess of the k-th
    of `start_indices(starts)`), and a rerun skips the starts already there.

    One start per process at a time, `jobs` processes at once (each start's CPU time is its own
    process's); with jobs > 1 the workers rebuild the problem from `config` and `starts`.
    `options`: further IPOPT options by name, for the IPOPT peers."""
    from jaxwalk import peers

    options = dict(options or {})
    folder.mkdir(parents=True, exist_ok=True)
    index = start_indices(starts)
    todo = [k for k, i in enumerate(index) if not (folder / f"{solver}_{i}.npz").is_file()]
    if not todo:
        return
    exact = solver != "slsqp" and hessian == "exact"
    if jobs == 1:
        peers.compile_functions(problem, x0[0], hessian=exact)
        for k in todo:
            path = folder / f"{solver}_{index[k]}.npz"
            _solve_peer(problem, x0[k], solver, path, max_time, hessian, options)
        return
    import concurrent.futures as cf
    import multiprocessing as mp

    args = (max_time, hessian, options)
    with cf.ProcessPoolExecutor(
        max_workers=min(jobs, len(todo)),
        mp_context=mp.get_context("spawn"),  # JAX's threads do not survive a fork
        initializer=_worker_init,
        initargs=(config, starts, exact),
    ) as pool:
        futures = [
            pool.submit(_worker_solve, k, solver, str(folder / f"{solver}_{index[k]}.npz"), *args)
            for k in todo
        ]
        for f in cf.as_completed(futures):
            f.result()


def _warm_points(problem, folder: Path, solver: str, starts):
    """The peer's final points of the starts (S, n, in `start_indices` order) and the closest
    multipliers there."""
    from jaxwalk import certify as C

    peer = solver[len(WARM) :]
    index = start_indices(starts)
    found = [io.read_npz(folder / f"{peer}_{i}.npz") for i in index]
    xs = [np.asarray(d["x"], np.float64) for d in found]
    # a peer without multipliers (SLSQP): certify_kkt_point looks for them from zero
    rows = [len(a) for a in C.jacobian(problem)(jnp.asarray(xs[0]))[1:3]]
    none = [np.zeros(m) for m in rows]
    eqs, ins = zip(*((d["lam_eq"], d["lam_in"]) if d["has_multipliers"] else none for d in found))
    c = problem.case.solver
    _, lam_eq, lam_in = C.certify_kkt_point(
        problem, np.stack(xs), np.stack(eqs), np.stack(ins),
        tol=c.tol, stat_tol=c.stat_tol, comp_tol=c.comp_tol,
    )  # fmt: skip
    return np.stack(xs), (lam_eq, lam_in, np.full(len(index), WARM_PENALTY))


def _solve_starts(problem, x0, settings, multipliers=None):
    """jaxwalk's batched solver from x0 (S, n), every start to its end, in one batch of S lanes
    on one device; `multipliers` (lam_eq, lam_in, mu) warm-start it (`search.start_all`).
    Returns (the `solver.Result`, compile seconds (the solve's programs loaded or compiled by a
    call that runs no step), wall and CPU seconds of the solve)."""
    from jaxwalk import search

    x = jnp.asarray(x0, jnp.float64)
    lanes = search.lanes_of([problem], np.zeros(len(x0), int))
    if multipliers is not None:
        multipliers = tuple(jnp.asarray(a, jnp.float64) for a in multipliers)
    state = search.start_all(lanes, x, settings, multipliers)
    until = jnp.full((len(x0),), settings.max_evals, jnp.int32)
    t = time.perf_counter()
    jax.block_until_ready(search.resume_all(lanes, state, jnp.zeros_like(until), settings))
    compile_s = time.perf_counter() - t
    t, c = time.perf_counter(), time.process_time()
    state = jax.block_until_ready(search.resume_all(lanes, state, until, settings))
    wall, cpu = time.perf_counter() - t, time.process_time() - c
    return search.S.result(state), compile_s, wall, cpu


def _jaxwalk_starts(
    problem, x0, folder: Path, name: str = "jaxwalk", multipliers=None, index=None
) -> None:
    """jaxwalk's batched solver on the same starts, all at once (its way of running), timed as
    CPU seconds of this process (every core it used) and wall seconds; `multipliers` warm-start
    it (`search.start_all`), its results filed as `name` under the starts' indices `index`
    (default 0, 1, ...)."""
    from jaxwalk import search

    settings = search.settings_of(problem.case)
    r, compile_s, wall, cpu = _solve_starts(problem, x0, settings, multipliers)
    index = list(range(len(x0))) if index is None else list(index)
    for k, i in enumerate(index):
        io.write_npz(
            folder / f"{name}_{i}.npz",
            x=np.asarray(r.x[k]),
            lam_eq=np.asarray(r.lam_eq[k]),
            lam_in=np.asarray(r.lam_in[k]),
            has_multipliers=True,
            iterations=int(r.n_evals[k]),
            time_s=cpu / len(x0),
            status="certified by its own test" if bool(r.converged[k]) else "budget",
            max_time=0.0,
        )
    io.write_json(
        folder / f"{name}_batch.json",
        {"starts": len(x0), "wall_s": wall, "cpu_s": cpu, "compile_s": compile_s},
    )


def bench_peers(
    config: str = "sweeps/paper.toml",
    starts=8,
    out: str = "results/bench/peers",
    solvers=("jaxwalk", "ipopt", "slsqp"),
    max_time: float = 1800.0,
    ipopt_hessian: str = "limited-memory",
    jobs: int = 1,
    ipopt_options: dict | None = None,
) -> dict:
    """The same starts of the sweep file's first case, the same NLP, the same certificate, for
    jaxwalk's batched solver and each peer: results/bench/peers.json and peers.md. `starts`:
    the first K starts (an int) or a list of start indices (`start_indices`).

    Each (solver, start) result is kept in out/ as it finishes, so an interrupted run resumes
    (jaxwalk's batch as a whole: delete its files to rerun it). Times are CPU
    seconds per start on this machine (jaxwalk: the batch's CPU time divided by the starts).
    `ipopt_options`: further IPOPT options by name (for example limited_memory_max_history),
    recorded with each start they solved.
    """
    import dataclasses

    from jaxwalk import certify as C
    from jaxwalk import search

    folder = Path(out)
    check_polish_inputs(folder, starts, solvers)
    folder.mkdir(parents=True, exist_ok=True)
    index = start_indices(starts)
    problem, x0 = peer_starts(config, starts)
    for s in solvers:
        if s == "jaxwalk" or s.startswith(WARM):
            done = all((folder / f"{s}_{i}.npz").is_file() for i in index)
            if not (done and (folder / f"{s}_batch.json").is_file()):
                if s == "jaxwalk":
                    _jaxwalk_starts(problem, x0, folder, index=index)
                else:
                    xs, multipliers = _warm_points(problem, folder, s, starts)
                    _jaxwalk_starts(problem, xs, folder, s, multipliers, index)
        else:
            run_peer(
                problem, x0, s, folder, max_time,
                hessian=ipopt_hessian, jobs=jobs, config=config, starts=starts,
                options=ipopt_options,
            )  # fmt: skip
    rows = {}
    c = problem.case.solver
    for s in solvers:
        per = []
        for i in index:
            path = folder / f"{s}_{i}.npz"
            if not path.is_file():
                continue
            d = io.read_npz(path)
            x = jnp.asarray(d["x"])
            cost = float(search.assess(problem, problem.ctrl(x))[0])
            if bool(d["has_multipliers"]):
                lam_eq, lam_in = d["lam_eq"], d["lam_in"]
            else:  # SLSQP without multipliers: certify_kkt_point looks for the best ones
                m_eq, m_in = (len(a) for a in C.jacobian(problem)(x)[1:3])
                lam_eq, lam_in = np.zeros(m_eq), np.zeros(m_in)
            cert = jax.tree.map(
                lambda a: a[0],
                C.certify_kkt_point(
                    problem, x, lam_eq, lam_in, tol=c.tol, stat_tol=c.stat_tol, comp_tol=c.comp_tol
                )[0],
            )
            per.append(
                {
                    "start": i,
                    "cost_J": cost,
                    "certified": bool(cert.certified),
                    "feasible": bool(cert.feasible),
                    "max_violation": float(cert.max_violation),
                    "stationarity": float(cert.stationarity),
                    "complementarity": float(cert.complementarity),
                    "iterations": int(d["iterations"]),
                    "cpu_s": float(d["time_s"]),
                    "status": str(d["status"]),
                    "capped_at_s": float(d["max_time"]) or None,
                    **({"hessian": str(d["hessian"])} if s != "slsqp" and "hessian" in d else {}),
                    **(
                        {"ipopt_options": json.loads(str(d["ipopt_options"]))}
                        if s != "slsqp" and "ipopt_options" in d
                        else {}
                    ),
                }
            )
        n_cert = sum(p["certified"] for p in per)
        total = sum(p["cpu_s"] for p in per)
        rows[s] = {
            "starts": per,
            "n_certified": n_cert,
            "cpu_s_total": total,
            "cpu_s_per_certified_start": total / n_cert if n_cert else None,
        }
    res = {
        "config": dataclasses.asdict(problem.case),
        "starts": len(index),
        "start_indices": index,
        "machine": {
            **search._machine(),
            "python": platform.python_version(),
            "jax": jax.__version__,
        },
        "solvers": rows,
    }
    if (folder / "jaxwalk_batch.json").is_file():
        res["jaxwalk_batch"] = io.read_json(folder / "jaxwalk_batch.json")
    io.write_json(folder.parent / "peers.json", res)
    io.write_text(folder.parent / "peers.md", _peers_markdown(res))
    print(_peers_markdown(res))
    return res


def _ranges(index) -> str:
    """0, 1, 2, 5, 7, 8 -> '0-2, 5, 7-8'."""
    runs = []
    for i in index:
        if runs and i == runs[-1][1] + 1:
            runs[-1][1] = i
        else:
            runs.append([i, i])
    return ", ".join(f"{a}" if a == b else f"{a}-{b}" for a, b in runs)


def _capped(p: dict) -> bool:
    """A peer's start stopped by its CPU cap, not by its own convergence test."""
    return bool(p["capped_at_s"]) and p["cpu_s"] >= p["capped_at_s"]


def _peers_markdown(res: dict) -> str:
    names = list(res["solvers"])
    index = res.get("start_indices", list(range(res["starts"])))
    which = "" if index == list(range(res["starts"])) else " (" + _ranges(index) + ")"
    lines = [
        f"# Peers on the same {res['starts']} starts{which} of `{res['config']['name']}`",
        "",
        "Exact cost of eq. 5 (J per step), the certificate (`jaxwalk.certify`: feasibility in "
        "own units, scaled stationarity and complementarity) and CPU seconds per start, "
        f"measured on {res['machine']['cpu']}. Each (solver, start) is solved once and kept in "
        "`peers/`; a rerun solves only what is missing there (delete a file to redo it).",
        "",
    ]
    for s in names:
        per = res["solvers"][s]["starts"]
        if s == "jaxwalk" or not per:
            continue
        if s.startswith(WARM):
            lines.append(
                f"- {s}: jaxwalk warm-started at {s[len(WARM) :]}'s final point of each start, "
                f"with the closest multipliers there and the first penalty {WARM_PENALTY:g}"
            )
            continue
        caps = sorted({p["capped_at_s"] for p in per if p["capped_at_s"]})
        ipopt_how = (
            "exact sparse Jacobians, "
            + "/".join(sorted({p.get("hessian", "limited-memory") for p in per}))
            + " Hessian, tol 1e-8"
        )
        opts = sorted({json.dumps(p.get("ipopt_options", {}), sort_keys=True) for p in per})
        if opts != ["{}"]:
            ipopt_how += ", options " + " / ".join(
                ", ".join(f"{k} = {v}" for k, v in json.loads(o).items()) or "none" for o in opts
            )
        how = {
            "ipopt": ipopt_how,
            POLISH: "IPOPT warm-started at jaxwalk's final point and multipliers, " + ipopt_how,
            "slsqp": "finite-difference derivatives",
        }[s]
        lines.append(
            f"- {s}: {how}; CPU cap per start {'/'.join(f'{c:.0f}' for c in caps)} s; "
            f"stopped on its own test on {sum(not _capped(p) for p in per)} of {len(per)}"
        )
    lines += [
        "",
        "| start | " + " | ".join(names) + " |",
        "|---|" + "---|" * len(names),
    ]
    for i in res.get("start_indices", range(res["starts"])):
        cells = []
        for s in names:
            per = {p["start"]: p for p in res["solvers"][s]["starts"]}
            p = per.get(i)
            if p is None:
                cells.append("-")
                continue
            mark = "certified" if p["certified"] else f"stat {p['stationarity']:.1e}"
            cap = " (capped)" if _capped(p) else ""
            cells.append(f"{p['cost_J']:.2f} J, {mark}, {p['iterations']} it, "
                         f"{p['cpu_s']:.0f} s{cap}")  # fmt: skip
        lines.append(f"| {i} | " + " | ".join(cells) + " |")
    lines.append("")
    lines.append(
        "| | "
        + " | ".join(
            f"{s}: {r['n_certified']} certified, "
            + (
                f"{r['cpu_s_per_certified_start']:.0f} CPU s per certified start"
                if r["cpu_s_per_certified_start"]
                else "no certified start"
            )
            for s, r in res["solvers"].items()
        )
        + " |"
    )
    return "\n".join(lines) + "\n"


# --- jaxwalk bench stabiliser -----------------------------------------------------------------

STABILISER_SEED = 2000
"""Trial t of `bench stabiliser` draws its model errors from seed STABILISER_SEED + t: disjoint
from the seeds of `jaxwalk simulate` and `baseline` (simulate.TRIAL_SEED + t), so that the
numbers those commands report are not the ones the gains were chosen on."""


@functools.cache
def _stabiliser_reference(case_dir: str, plan_name: str):
    """(robot, Reference) of a case's plan, read and built once per worker process (a walk
    is one of hundreds on the same two plans)."""
    from jaxwalk import simulate as S

    plan, run = S.load_plan(case_dir)
    if plan_name == "baseline":
        plan = io.read_npz(Path(case_dir) / "baseline_plan.npz", io.BEST_KEYS)
    cfg = run["config"]
    robot = load_robot(cfg["robot"])  # run.json checked by load_plan (records.RunRecord)
    return robot, S.Reference.from_plan(robot, plan, cfg["stride"], cfg["width"])


def _stabiliser_walk(case_dir: str, plan_name: str, gains: dict, seed: int | None, steps: int):
    """One closed-loop walk (a worker's job): (steps completed, median J per executed step)."""
    from jaxwalk import simulate as S

    robot, ref = _stabiliser_reference(case_dir, plan_name)
    errors = S.ModelErrors() if seed is None else S.DEFAULT_ERRORS
    res = S.simulate(
        robot,
        ref,
        S.SimSettings(steps=steps, gains=S.Gains(**gains), errors=errors, seed=seed or 0),
    )
    cost = float(np.median(res.cost_per_step)) if res.cost_per_step else None
    return res.steps_completed, cost


def bench_stabiliser(
    case_dir: str,
    out: str,
    *,
    k_p=(0.5, 1.0, 2.0),
    k_c=(1.5, 2.0, 3.0, 6.0),
    servo_kp=None,
    servo_kd=None,
    footstep_correction=(True,),
    zmp_blend=None,
    trials: int = 10,
    steps: int = 10,
    jobs: int = 1,
) -> dict:
    """The ZMP stabiliser (simulate.Gains, paper eq. 20) over a grid of (k_p, k_c) with
    k_c > k_p, and switched off, on the case's best step and on its capture-point baseline
    (where `jaxwalk baseline` has written baseline_plan.npz): the nominal model and `trials`
    perturbed ones (seeds STABILISER_SEED + t) per setting; writes out/stabiliser.json and .md.

    The servo gains are the defaults, or every (servo_kp, servo_kd) of the given lists (a
    robot of another size needs its own: the Berkeley Humanoid falls with biped12's), each with
    the footstep correction on and/or off (`footstep_correction`: on the Berkeley Humanoid it
    makes the lateral sway grow from step to step) and each ZMP blend (`zmp_blend`, s). A
    setting's score is the fraction of walks (both plans, nominal and trials) that complete
    every step."""
    import concurrent.futures as cf
    import dataclasses
    import itertools
    import multiprocessing as mp

    from jaxwalk import search
    from jaxwalk import simulate as S

    case = Path(case_dir)
    S.load_plan(case)  # a missing or broken case fails before any walk
    versions = search._versions()  # read before the walks: the code that made the numbers
    plans = ["optimum"] + (["baseline"] if (case / "baseline_plan.npz").is_file() else [])
    default = dataclasses.asdict(S.Gains())
    settings = []
    for blend, fc, skp, skd in itertools.product(
        zmp_blend or (default["zmp_blend"],),
        footstep_correction,
        servo_kp or (default["servo_kp"],),
        servo_kd or (default["servo_kd"],),
    ):
        base = {**default, "servo_kp": float(skp), "servo_kd": float(skd),
                "footstep_correction": bool(fc), "zmp_blend": float(blend)}  # fmt: skip
        settings += [{**base, "balance": False}] + [
            {**base, "k_p": float(p), "k_c": float(c)} for p in k_p for c in k_c if c > p
        ]
    seeds = [None] + [STABILISER_SEED + t for t in range(trials)]
    jobs_list = [(s, p, seed) for s in range(len(settings)) for p in plans for seed in seeds]
    t0 = time.perf_counter()
    with cf.ProcessPoolExecutor(max_workers=jobs, mp_context=mp.get_context("spawn")) as pool:
        walks = list(
            pool.map(
                _stabiliser_walk,
                *zip(*[(str(case), p, settings[s], seed, steps) for s, p, seed in jobs_list]),
            )
        )
    rows = []
    for s, gains in enumerate(settings):
        row = {"gains": gains, "plans": {}}
        for p in plans:
            mine = [w for (si, pi, _), w in zip(jobs_list, walks) if si == s and pi == p]
            costs = [c for _, c in mine if c is not None]
            row["plans"][p] = {
                "steps_completed": [n for n, _ in mine],  # nominal first, then the trials
                "walked_all": sum(n == steps for n, _ in mine),
                "walks": len(mine),
                "cost_per_step_median": float(np.median(costs)) if costs else None,
            }
        row["score"] = sum(v["walked_all"] for v in row["plans"].values()) / sum(
            v["walks"] for v in row["plans"].values()
        )
        rows.append(row)
    res = {
        "case": str(case),
        "plans": plans,
        "steps": steps,
        "trials": trials,
        "trial_seeds": seeds[1:],
        "trial_errors": dataclasses.asdict(S.DEFAULT_ERRORS),
        "settings": rows,
        "wall_s": time.perf_counter() - t0,
        "jobs": jobs,
        "versions": versions,
    }
    folder = Path(out)
    io.write_json(folder / "stabiliser.json", res)
    io.write_text(folder / "stabiliser.md", _stabiliser_markdown(res))
    print(_stabiliser_markdown(res))
    return res


def _stabiliser_markdown(res: dict) -> str:
    plans = res["plans"]
    lines = [
        f"# The ZMP stabiliser's gains on {res['case']}",
        "",
        f"{res['steps']} steps; the nominal model and {res['trials']} perturbed trials "
        f"(seeds {res['trial_seeds'][0]}-{res['trial_seeds'][-1]}) per plan; servo gains "
        "kp in N m/rad, kd in N m s/rad. "
        f"{res['wall_s']:.0f} s wall in {res['jobs']} processes.",
        "",
        "| ZMP blend (s) | servo kp | servo kd | footstep correction | k_p (1/s) | k_c (1/s) | "
        + " | ".join(f"{p}: walked all steps | {p}: steps per walk | {p}: J/step" for p in plans)
        + " |",
        "|---|---|---|---|---|---|" + "---|---|---|" * len(plans),
    ]
    for row in res["settings"]:
        g = row["gains"]
        blend = g.get("zmp_blend", 0.03)  # records from before the axis ran at 0.03 s
        head = [f"{blend:g}", f"{g['servo_kp']:g}", f"{g['servo_kd']:g}"]
        head.append("on" if g.get("footstep_correction", True) else "off")
        head += ["off", "off"] if not g["balance"] else [f"{g['k_p']:g}", f"{g['k_c']:g}"]
        cells = []
        for p in plans:
            v = row["plans"][p]
            c = v["cost_per_step_median"]
            cells += [
                f"{v['walked_all']}/{v['walks']}",
                " ".join(str(n) for n in v["steps_completed"]),
                "-" if c is None else f"{c:.1f}",
            ]
        lines.append("| " + " | ".join(head + cells) + " |")
    lines.append("")
    return "\n".join(lines)


# --- jaxwalk bench trip: where one solver trip's time goes ------------------------------------


def bench_tighten(
    against, starts, config: str = "sweeps/paper.toml", tol: float = 1e-6, out=None
) -> dict:
    """How much of a certified point's cost is the feasibility tolerance's: each listed start's
    certified point of an earlier run (`against`, its solutions.npz) warm-started with the
    multipliers that certified it and the first penalty WARM_PENALTY, and solved again with the
    solver's feasibility test `tol` in every group's own unit instead of the case's
    ``solver.tol``; the exact cost before and after, the violations, the linearisations and how
    far the point moved. A point that is a minimum of the NLP itself moves by its violation
    only; one whose cost rests on its violation (a row met to 3e-4 of the allowed 1e-3 with a
    large multiplier) moves to another point. tighten.json and tighten.md in `out`."""
    import dataclasses

    from jaxwalk import certify as C
    from jaxwalk import search
    from jaxwalk.config import load_sweep

    search._git_commit()  # the code this process runs, read before anything can change it
    index = start_indices(starts)
    base = load_sweep(config)[0]
    case = dataclasses.replace(base, n_starts=len(index))
    problem = search.prepare(case, config)
    sol = io.read_npz(against)
    if len(sol["cost"]) <= index[-1]:
        raise InputError(f"{against}: has {len(sol['cost'])} starts, start {index[-1]} asked")
    bad = [i for i in index if not bool(sol["converged"][i])]
    if bad:
        raise InputError(f"{against}: start {bad[0]} is not certified there")
    c = case.solver
    # the solver's feasibility test as a case's `solve_tol` sets it (`search.settings_of`)
    tight = dataclasses.replace(case, solver=dataclasses.replace(c, solve_tol=tol))
    settings = search.settings_of(tight)
    x0 = np.asarray(problem.x_of(jnp.asarray(sol["ctrl"][index])), np.float64)
    multipliers = (sol["lam_eq"][index], sol["lam_in"][index], np.full(len(index), WARM_PENALTY))
    r, compile_s, solve_s, _ = _solve_starts(problem, x0, settings, multipliers)
    x = np.asarray(r.x, np.float64)
    cost = np.asarray(search.assess(problem, problem.ctrl(jnp.asarray(x)))[0])
    kw = dict(stat_tol=c.stat_tol, comp_tol=c.comp_tol)
    before = C.certify(problem, x0, sol["lam_eq"][index], sol["lam_in"][index], tol=c.tol, **kw)
    after, _, _ = C.certify_kkt_point(
        problem, x, np.asarray(r.lam_eq), np.asarray(r.lam_in), tol=tol, **kw
    )
    rows = []
    for k, i in enumerate(index):
        rows.append(
            {
                "start": i,
                "cost_before_J": float(sol["cost"][i]),
                "violation_before": float(before.max_violation[k]),
                "cost_after_J": float(cost[k]),
                "violation_after": float(after.max_violation[k]),
                "certified_at_tol": bool(after.certified[k]),
                "solver_converged": bool(r.converged[k]),
                "stationarity_after": float(after.stationarity[k]),
                "linearisations": int(r.n_evals[k]),
                "moved_max_abs": float(np.abs(x[k] - x0[k]).max()),
            }
        )
    res = {
        "config": config,
        "against": str(against),
        "tol": tol,
        "case_tol": c.tol,
        "starts": rows,
        "compile_s": compile_s,
        "solve_s": solve_s,
        "versions": search._versions(),
    }
    if out is not None:
        out = Path(out)
        io.write_json(out / "tighten.json", res)
        io.write_text(out / "tighten.md", _tighten_markdown(res))
    print(_tighten_markdown(res))
    return res


def _tighten_markdown(res: dict) -> str:
    lines = [
        f"# The certified points of `{res['against']}` with the feasibility test at "
        f"{res['tol']:g} instead of {res['case_tol']:g}",
        "",
        "Each start warm-started at its certified point and multipliers (first penalty "
        f"{WARM_PENALTY:g}); exact cost of eq. 5, largest violation in the groups' own units, "
        f"commit {res['versions']['commit']}.",
        "",
        "| start | cost before (J) | violation before | cost after (J) | change | violation after "
        "| certified at the tighter test | linearisations | max abs change of x |",
        "|---:|---:|---:|---:|---:|---:|---|---:|---:|",
    ]
    for p in res["starts"]:
        change = p["cost_after_J"] / p["cost_before_J"] - 1
        lines.append(
            f"| {p['start']} | {p['cost_before_J']:.4f} | {p['violation_before']:.1e} | "
            f"{p['cost_after_J']:.4f} | {100 * change:+.2f} % | {p['violation_after']:.1e} | "
            f"{'yes' if p['certified_at_tol'] else 'no'} | {p['linearisations']} | "
            f"{p['moved_max_abs']:.1e} |"
        )
    return "\n".join(lines) + "\n"


def bench_trip(config: str = "sweeps/paper.toml", lanes: int = 64, repeats: int = 5, out=None):
    """Each piece of one loop trip of the batched solver, jitted alone over `lanes` starts of the
    sweep file's first case (its dtype): the linearisation, one Gram matrix, a Jacobian-vector
    product, its transpose, the Cholesky, the linearised model's minimisation (`model_step`,
    `model_iters` Newton iterations) and 5 whole trips (`solver.resume`), as one vmap of the
    lanes and with the lanes one by one (`jax.lax.map`, what the search does on CPU). Medians of
    `repeats` runs after one warm-up, seconds per batch and per lane; writes `out` (JSON) if
    given."""
    import dataclasses

    from jaxwalk import problem as P
    from jaxwalk import search
    from jaxwalk import solver as S
    from jaxwalk.config import load_sweep

    case = dataclasses.replace(load_sweep(config)[0], n_starts=lanes)
    problem = search.prepare(case, config)
    dtype = case.solver.dtype
    key = jax.random.PRNGKey(case.seed)
    ctrl, _ = search.initial_guesses(problem, key, lanes, case.init, dtype)
    x0 = problem.x_of(ctrl)
    settings = search.settings_of(case)
    model = P.nlp_model(problem)
    lanes_p = search.lanes_of([problem], np.zeros(lanes, int))
    st = jax.block_until_ready(search.start_all(lanes_p, x0, settings))
    lin = st.lin
    _, _, d2 = jax.vmap(model.phi)(lin.power)
    d_eq = jnp.ones_like(lin.c_eq)
    d_in = (lin.c_in > -0.1).astype(lin.c_in.dtype)  # a plausible active set
    n = x0.shape[1]
    eye = jnp.broadcast_to(2.0 * jnp.eye(n, dtype=x0.dtype), (lanes, n, n))
    mu, nu = jnp.full((lanes,), 10.0, x0.dtype), jnp.full((lanes,), 1e-3, x0.dtype)
    trips = 5

    def step(lin, b, le, li, m, v):
        return S.model_step(model, lin, b, le, li, m, v, settings.model_iters)

    pieces = {
        "linearize": (jax.vmap(model.linearize), (x0,)),
        "gram": (jax.vmap(model.gram), (lin, d2, d_eq, d_in)),
        "jvp": (jax.vmap(model.jvp), (lin, x0)),
        "vjp": (jax.vmap(model.vjp), (lin, d2, lin.c_eq, lin.c_in)),
        "cholesky": (jax.vmap(jnp.linalg.cholesky), (eye,)),
        "model_step": (jax.vmap(step), (lin, st.b, st.lam_eq, st.lam_in, mu, nu)),
        f"trips_{trips}": (
            jax.vmap(lambda s, u: S.resume(model, s, u, settings)),
            (st, st.n_evals + trips),
        ),
        # the same trips with the lanes one after the other, as `search.resume_all` on CPU
        f"trips_{trips}_one_by_one": (
            lambda s, u: jax.lax.map(lambda a: S.resume(model, *a, settings), (s, u)),
            (st, st.n_evals + trips),
        ),
    }
    res = {"config": config, "lanes": lanes, "dtype": dtype, "repeats": repeats,
           "model_iters": settings.model_iters, "versions": search._versions(),
           "pieces": {}}  # fmt: skip
    for name, (fn, args) in pieces.items():
        t = time.perf_counter()
        compiled = jax.jit(fn).lower(*args).compile()
        compile_s = time.perf_counter() - t
        jax.block_until_ready(compiled(*args))
        run_s = _median_time(lambda compiled=compiled, args=args: compiled(*args), repeats)
        res["pieces"][name] = {
            "compile_s": compile_s,
            "run_s": run_s,
            "per_lane_ms": run_s / lanes * 1e3,
        }
        print(f"{name:12s} compile {compile_s:6.1f} s  {run_s * 1e3:8.1f} ms per batch  "
              f"{run_s / lanes * 1e3:7.2f} ms per lane", flush=True)  # fmt: skip
    if out is not None:
        io.write_json(Path(out), res)
    return res


_SOLVE_LINE = re.compile(
    r"compiled the batched solve in ([0-9.]+) s \(stored programs so far: (\d+) traced, "
    r"(\d+) loaded\)"
)
_GUESS_LINE = re.compile(r"guesses: .*, ([0-9.]+) s$")
_DEVICES_LINE = re.compile(r"solving in \d+ lanes \(([^)]*)\)")


def _run_child(cmd: list[str], log_path: Path, env: dict, what: str):
    """Run cmd with its output in log_path: (wall seconds, its rusage); raises with the log's
    tail, naming `what`, if it fails."""
    import subprocess

    t = time.perf_counter()
    with open(log_path, "w") as f:
        child = subprocess.Popen(cmd, stdout=f, stderr=subprocess.STDOUT, env=env)
        _, status, usage = os.wait4(child.pid, 0)
    wall = time.perf_counter() - t
    if os.waitstatus_to_exitcode(status) != 0:
        raise RuntimeError(f"{what} failed; its log:\n{log_path.read_text()[-3000:]}")
    return wall, usage


def bench_compile(
    config: str = "sweeps/compile_bench.toml", runs: int = 2, devices=None, pool=None, out=None
) -> dict:
    """What compiling costs a sweep: `jaxwalk sweep config` run `runs` times one after the
    other, each in its own process, all on one compilation cache that starts empty (a folder of
    this run's own, deleted after), so the first run traces and compiles everything and the
    later ones find it all stored (`programs.py`: the traced programs; jax's persistent cache:
    XLA's code). `devices`: the CPU device count of each run ($JAXWALK_HOST_DEVICES; one run
    per entry), else the default of every run; `pool`: the sweeps' --pool (lanes per device:
    equal lanes per device under two device counts make the same programs). Per run: wall
    seconds, the solve's compile as the sweep logs it (the first chunk's programs: start, solve
    and refill, loaded or traced, and their XLA code), the guesses' time (their program, then
    the IK), the stored programs traced and loaded, and the process's peak RSS. Writes `out`
    (JSON)."""
    import shutil
    import sys
    import tempfile

    from jaxwalk import search
    from jaxwalk.config import load_sweep

    cases = load_sweep(config)
    scratch = Path(tempfile.mkdtemp(prefix="jaxwalk-bench-compile-"))
    rows = []
    counts = list(devices) if devices else [None] * runs
    try:
        for i, count in enumerate(counts):
            env = {**os.environ, "JAXWALK_CACHE": str(scratch / "cache" / "xla")}
            if count is not None:
                env["JAXWALK_HOST_DEVICES"] = str(count)
                env["XLA_FLAGS"] = _without_device_count(env.get("XLA_FLAGS", ""))
            log_path = scratch / f"run{i}.log"
            cmd = [sys.executable, "-m", "jaxwalk.cli", "sweep", str(config)]
            cmd += ["--out", str(scratch / f"out{i}")]
            cmd += ["--pool", str(pool)] if pool is not None else []
            wall, usage = _run_child(cmd, log_path, env, f"run {i} of {config}")
            text = log_path.read_text()
            solve = _SOLVE_LINE.search(text)
            guesses = [float(m.group(1)) for m in map(_GUESS_LINE.search, text.splitlines()) if m]
            row = {
                "run": i + 1,
                "cache": "empty" if i == 0 else "from the runs before",
                "wall_s": wall,
                "solve_compile_s": float(solve.group(1)),
                "guesses_s": sum(guesses),
                "programs_traced": int(solve.group(2)),
                "programs_loaded": int(solve.group(3)),
                "devices": _DEVICES_LINE.search(text).group(1),
                "peak_rss_gb": usage.ru_maxrss / 2**20,  # kB on Linux
            }
            rows.append(row)
            print(
                f"run {i + 1} ({row['devices']}): wall {wall:.1f} s, solve compiled in "
                f"{row['solve_compile_s']:.1f} s, guesses {row['guesses_s']:.1f} s, stored "
                f"programs {row['programs_traced']} traced / {row['programs_loaded']} loaded, "
                f"peak RSS {row['peak_rss_gb']:.1f} GB"
            )
    finally:
        shutil.rmtree(scratch, ignore_errors=True)
    res = {
        "config": str(config),
        "cases": len(cases),
        "starts_per_case": cases[0].n_starts,
        "pool": pool,
        "machine": {**search._machine(), "python": platform.python_version()},
        "runs": rows,
    }
    if out is not None:
        io.write_json(out, res)
        print(f"wrote {out}")
    return res


def _without_device_count(flags: str) -> str:
    """$XLA_FLAGS without a CPU device count (a child's count comes from $JAXWALK_HOST_DEVICES)."""
    from jaxwalk.runtime import _COUNT_FLAG

    return re.sub(rf"\s*--{_COUNT_FLAG}=\S*", "", flags).strip()


# what must be the same, start by start, whatever the devices (search.run_pool)
_SAME = ("cost_J", "certified", "evaluations", "stationarity", "complementarity", "max_violation")


def _search_child(config, starts, pool, folder: Path, env: dict, extra: list, what: str) -> dict:
    """`jaxwalk bench search` of the sweep's first `starts` starts in `pool` lanes per device,
    in a child process (env, further arguments `extra`) writing into folder: its wall, solve,
    compile and load, CPU seconds and results, start by start; printed in one line."""
    import sys

    cmd = [sys.executable, "-m", "jaxwalk.cli", "bench", "search", "--config", config]
    cmd += ["--starts", str(starts), "--pool", str(pool), "--out", str(folder), *extra]
    folder.mkdir(parents=True, exist_ok=True)
    wall, usage = _run_child(cmd, folder / "log.txt", env, f"bench search with {what}")
    res = json.loads((folder / "search.json").read_text())
    cpu = usage.ru_utime + usage.ru_stime
    print(
        f"{what}: wall {wall:.0f} s, solve {res['solve_s']:.0f} s, compile {res['compile_s']:.0f}"
        f" s, CPU {100 * cpu / wall:.0f} % of the wall, {res['n_converged']}/{starts} certified",
        flush=True,
    )
    return {
        "devices": res["devices"],
        "lanes": res["lanes"],
        "wall_s": wall,
        "solve_s": res["solve_s"],
        "compile_s": res["compile_s"],
        "cpu_s": cpu,
        "cpu_percent_of_wall": 100 * cpu / wall,
        "n_converged": res["n_converged"],
        "evaluations_used": res["evaluations_used"],
        "solve_ms_per_linearisation": 1e3 * res["solve_s"] / res["evaluations_used"],
        "starts": [{k: s[k] for k in ("start",) + _SAME} for s in res["starts"]],
    }


def _medians(runs: list[dict], keys) -> dict:
    """The median of each of `keys` over the child runs of one variant (the machine drifts)."""
    return {k: float(np.median([x[k] for x in runs])) for k in keys}


def _write_bench(out: Path, stem: str, res: dict, md: str) -> dict:
    """out/stem.json and out/stem.md of a bench, the table printed too; returns res."""
    io.write_json(out / f"{stem}.json", res)
    io.write_text(out / f"{stem}.md", md)
    print(md)
    return res


def bench_devices(
    config="sweeps/paper.toml", starts=16, pool=8, counts=(1, 2), repeats=1, out="out/bench"
) -> dict:
    """The CPU as one device against one device per core: `jaxwalk bench search` of the first
    `starts` starts of the sweep's first case in `pool` lanes per device, in a child process per
    device count in `counts` ($JAXWALK_HOST_DEVICES), the counts taking turns `repeats` times
    (the machine's speed drifts; medians). Per run the wall, the solve, the compile and load of
    the programs, the CPU seconds (the child's user and system time); and whether every start
    ended the same (cost, certificate, evaluations, stationarity, complementarity, violation) at
    every count, which `search.run_pool` promises. Writes `out/devices.json` and `devices.md`,
    each run's tables in `out/devices_D_rR/`."""
    from jaxwalk import runtime, search

    out = Path(out)
    env = {**os.environ, "XLA_FLAGS": _without_device_count(os.environ.get("XLA_FLAGS", ""))}
    runs = []
    for r in range(repeats):
        for count in counts:
            folder = out / f"devices_{count}_r{r + 1}"
            child_env = {**env, runtime.DEVICES_ENV: str(count)}
            run = _search_child(config, starts, pool, folder, child_env, [], f"{count} devices")
            runs.append({"asked": count, "repeat": r + 1, **run})
    first = runs[0]["starts"]
    same = all(s == f for run in runs for s, f in zip(run["starts"], first))
    per = {}
    for count in counts:
        mine = [x for x in runs if x["asked"] == count]
        per[str(count)] = _medians(mine, ("wall_s", "solve_s", "compile_s", "cpu_percent_of_wall"))
    base = per[str(counts[0])]
    for v in per.values():
        v["solve_speedup"] = base["solve_s"] / v["solve_s"]
        v["wall_speedup"] = base["wall_s"] / v["wall_s"]
    res = {
        "config": str(config),
        "starts": starts,
        "pool": pool,
        "counts": list(counts),
        "repeats": repeats,
        "cores": usable_cores(),
        "versions": search._versions(),
        "every_start_the_same": same,
        "medians": per,
        "runs": [{k: v for k, v in x.items() if k != "starts"} for x in runs],
        "starts_of_first_run": first,
    }
    return _write_bench(out, "devices", res, _devices_markdown(res))


def _devices_markdown(res: dict) -> str:
    same = (
        "**the same** (cost, certificate, evaluations, stationarity, complementarity, "
        "violation) in every run."
        if res["every_start_the_same"]
        else "**not** the same in every run: see devices.json."
    )
    lines = [
        f"# One CPU device or one per core: the first {res['starts']} starts of "
        f"`{res['config']}`, {res['pool']} lanes per device",
        "",
        f"{res['cores']} cores; each count in its own process, the counts taking turns "
        f"{res['repeats']} time(s); medians. Every start ended {same}",
        "",
        "| devices | wall (s) | solve (s) | compile and load (s) | CPU % of wall | solve speed-up "
        "|",
        "| ---: | ---: | ---: | ---: | ---: | ---: |",
    ]
    for count, v in res["medians"].items():
        lines.append(
            f"| {count} | {v['wall_s']:.0f} | {v['solve_s']:.0f} | {v['compile_s']:.1f} | "
            f"{v['cpu_percent_of_wall']:.0f} | {v['solve_speedup']:.2f}x |"
        )
    return "\n".join(lines + _runs_table(res, "devices", lambda x: x["devices"]))


def bench_newton(
    config="sweeps/paper.toml", starts=16, pool=8, tols=(0.0, 1e-3), repeats=2, out="out/bench"
) -> dict:
    """All Newton iterations on each step's linearised model against ending them early
    (`solver.model_step`, the case's ``solver.model_tol``): `jaxwalk bench search` of the
    first `starts` starts of the sweep's first case in `pool` lanes per device, in a child
    process per value of `tols`, the values taking turns `repeats` times (the machine's speed
    drifts; medians). Per value: certified starts, their best and median cost, linearisations,
    the solve's time and its time per linearisation, and whether its runs repeated each other
    start by start. Writes `out/newton.json` and `newton.md`, each run's tables in
    `out/newton_T_rR/`."""
    from jaxwalk import search

    out = Path(out)
    runs = []
    for r in range(repeats):
        for tol in tols:
            folder = out / f"newton_{tol:g}_r{r + 1}"
            extra = ["--model-tol", repr(float(tol))]
            run = _search_child(config, starts, pool, folder, dict(os.environ), extra,
                                f"model_tol {tol:g}")  # fmt: skip
            runs.append({"model_tol": float(tol), "repeat": r + 1, **run})
    per = {}
    for tol in tols:
        mine = [x for x in runs if x["model_tol"] == float(tol)]
        v = _medians(mine, ("wall_s", "solve_s", "compile_s", "solve_ms_per_linearisation"))
        first = mine[0]["starts"]
        cert = [s_["cost_J"] for s_ in first if s_["certified"]]
        v.update(
            n_converged=len(cert),
            best_certified_J=min(cert) if cert else None,
            median_certified_J=float(np.median(cert)) if cert else None,
            evaluations_used=mine[0]["evaluations_used"],
            runs_repeat_each_other=all(x["starts"] == first for x in mine),
        )
        per[f"{tol:g}"] = v
    base = per[f"{tols[0]:g}"]
    for v in per.values():
        v["solve_speedup"] = base["solve_s"] / v["solve_s"]
        v["per_linearisation_speedup"] = (
            base["solve_ms_per_linearisation"] / v["solve_ms_per_linearisation"]
        )
    res = {
        "config": str(config),
        "starts": starts,
        "pool": pool,
        "tols": [float(t) for t in tols],
        "repeats": repeats,
        "cores": usable_cores(),
        "versions": search._versions(),
        "medians": per,
        "runs": [{k: v for k, v in x.items() if k != "starts"} for x in runs],
        "starts_by_run": {f"{x['model_tol']:g}_r{x['repeat']}": x["starts"] for x in runs},
    }
    return _write_bench(out, "newton", res, _newton_markdown(res))


def _newton_markdown(res: dict) -> str:
    lines = [
        f"# Newton iterations on the linearised model: all of them or until the model is "
        f"minimised, the first {res['starts']} starts of `{res['config']}`",
        "",
        f"{res['cores']} cores, {res['pool']} lanes per device; each value in its own process, "
        f"the values taking turns {res['repeats']} time(s); times are medians, results those "
        "of the first run (`newton.json` has every start of every run).",
        "",
        "| model_tol | certified | best (J) | median (J) | linearisations | solve (s) | "
        "ms per linearisation | solve speed-up | per linearisation | runs repeat |",
        "| ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | --- |",
    ]
    for tol, v in res["medians"].items():
        best = f"{v['best_certified_J']:.4f}" if v["best_certified_J"] is not None else "-"
        med = f"{v['median_certified_J']:.4f}" if v["median_certified_J"] is not None else "-"
        lines.append(
            f"| {tol} | {v['n_converged']}/{res['starts']} | {best} | {med} | "
            f"{v['evaluations_used']} | {v['solve_s']:.0f} | "
            f"{v['solve_ms_per_linearisation']:.2f} | {v['solve_speedup']:.2f}x | "
            f"{v['per_linearisation_speedup']:.2f}x | "
            f"{'yes' if v['runs_repeat_each_other'] else 'no'} |"
        )
    return "\n".join(lines + _runs_table(res, "model_tol", lambda x: f"{x['model_tol']:g}"))


def _runs_table(res: dict, label: str, value) -> list[str]:
    """The markdown lines of every child run of a bench (`_search_child`), by `label`."""
    lines = ["", f"| {label} | run | wall (s) | solve (s) | compile (s) | certified |",
             "| ---: | ---: | ---: | ---: | ---: | ---: |"]  # fmt: skip
    for x in res["runs"]:
        lines.append(
            f"| {value(x)} | {x['repeat']} | {x['wall_s']:.0f} | {x['solve_s']:.0f} | "
            f"{x['compile_s']:.1f} | {x['n_converged']}/{res['starts']} |"
        )
    return lines + [""]
