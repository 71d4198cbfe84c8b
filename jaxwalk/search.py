"""The global search (section IV-C) and the sweep command: many starts, one jitted vmapped solve.

run_sweep -> run_pool over a CaseJob per case (jit: guesses -> vmap(al_minimize) over lanes that
each hold one start of one case) -> judge (float64: exact cost, violations in own units,
convergence) -> files of results.md, written atomically with run.json last, so a case with
run.json is complete and a rerun skips it. The cases of a sweep with one robot and layout share
one compiled program and one pool of lanes. run_case and global_search are the one-case forms.
"""

from __future__ import annotations

import ctypes
import dataclasses
import functools
import gc
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import NamedTuple

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from jaxwalk import guess, io, programs, records
from jaxwalk import problem as P
from jaxwalk import solver as S
from jaxwalk.certify import Certificate, certify_kkt_point
from jaxwalk.config import CaseConfig, ConfigError, check_against_robot
from jaxwalk.robot import load_robot
from jaxwalk.runtime import Hosts, available_memory, usable_cores
from jaxwalk.verify import verify_best


def settings_of(case: CaseConfig) -> S.Settings:
    """The solver's settings for a case. The rows are scaled (problem.GROUPS) so that a scaled
    violation of FEAS_TOL is within the certificate's own-unit tolerance; the first penalty is
    the case's ``solver.penalty_init``.

    Measured on the first start of the paper case (trace of 500 linearisations): BFGS pairs
    adding more than 1e3 of curvature are kinks of the rows, not the smooth remainder B models
    (the exact Hessian minus the linearisation's part has eigenvalues within -1e3 .. 5e3), and
    skipping them lowered the cost after 150 steps from 6.7 to 6.1 J. The penalty's growth test
    is the case's ``solver.violation_decrease`` (default 0.9: grow only when the violation fell
    by less than 10%; ALGENCAN's 0.5 is faster on the paper case and ends more starts of the
    short quick step in its second minimum, results/bench/penalty_growth). The solver's
    feasibility test is the case's ``solver.solve_tol`` (default 1e-6, never looser than a
    tighter ``solver.tol``; ``None``, an older run's, is ``solver.tol``), FEAS_TOL scaled by
    solve_tol / tol since FEAS_TOL stands for ``solver.tol``."""
    c = case.solver
    return S.Settings(
        max_evals=c.max_evals,
        max_outer=c.max_outer,
        max_inner=c.max_inner,
        feas_tol=P.FEAS_TOL * (1.0 if c.solve_tol is None else min(c.solve_tol, c.tol) / c.tol),
        stat_tol=c.stat_tol,
        comp_tol=c.comp_tol,
        penalty_init=c.penalty_init,
        model_tol=c.model_tol,
        violation_decrease=c.violation_decrease,
        sqp_rounds=c.sqp_rounds,
        curvature_max=1e3,
        inner_pred=1e-6,
    )


def check_case(case: CaseConfig, path=None):
    """Reject what the search cannot do or the robot cannot walk, naming the file and key, before
    anything compiles. Returns the loaded robot."""
    robot = load_robot(case.robot)
    knee = [robot.angle_limit[k] for k, n in enumerate(robot.leg_joints) if "knee" in n]
    check_against_robot(
        case,
        leg_reach=guess.leg_reach(robot),
        hip_half_width=guess.hip_half_width(robot),
        sole_half_width=robot.sole_rect[2],
        knee_limits=tuple(knee[0]) if knee else (-np.inf, np.inf),
        path=path,
    )
    return robot


def prepare(case: CaseConfig, path=None) -> P.Problem:
    """Load the robot, reject what it cannot walk (naming the key), build the problem."""
    problem = P.make_problem(check_case(case, path), case)
    errors = P.boundary_errors(problem, case.solver.tol)
    if errors:
        where = f"{path}: case '{case.name}'" if path else f"case '{case.name}'"
        key, group, v = errors[0]
        unit = P.GROUPS[group][1]
        raise ConfigError(
            f"{where}: key '{key}' violates {group} by {v:.3g} {unit} at its boundary, where no"
            f" decision variable can change it (tolerance {case.solver.tol:g} {unit})"
        )
    return problem


def memory_needed(problem: P.Problem) -> int:
    """Bytes a search of the problem's case holds for its starts, a lower bound: per start the
    float64 iterate, multipliers and constraint values of its solution and certificate (four
    copies of n + m_eq + m_in) and the constraint values of the dense-grid assessment. The pool's
    lanes add a fixed amount that does not grow with the starts (about 6.5 GB RSS for 64 lanes of
    the paper case, measured)."""
    rows = P.nlp_rows(problem)
    dense = P.row_samples(problem, len(problem.dense_t))
    m_dense = sum(len(dense[g]) for g in P.IN_GROUPS)
    per_start = 8 * (4 * (problem.n_free + len(rows["eq"]) + len(rows["in"])) + m_dense)
    return problem.case.n_starts * per_start


def check_memory(problem: P.Problem, path=None) -> None:
    """Refuse a search whose starts alone would not fit in the memory this machine has free."""
    case = problem.case
    need = memory_needed(problem)
    free = _memory_available()
    if free is not None and need > free:
        where = f"{path}: case '{case.name}'" if path else f"case '{case.name}'"
        raise ConfigError(
            f"{where}: key 'n_starts' = {case.n_starts} needs at least {need / 2**30:.1f} GiB "
            f"({need / case.n_starts / 2**10:.0f} KiB per start) and {free / 2**30:.1f} GiB is "
            f"free; use at most {int(free // (need / case.n_starts))} starts per case"
        )


def _memory_available() -> int | None:
    """Free memory of the default device: the accelerator's own, or the host's MemAvailable."""
    device = jax.devices()[0]
    stats = device.memory_stats() if device.platform != "cpu" else None
    if stats and "bytes_limit" in stats:
        return int(stats["bytes_limit"] - stats.get("bytes_in_use", 0))
    return available_memory()


def initial_guesses(problem, key, n, strategy, dtype):
    """(n, 12, Np) initial control points and the IK count; the pelvis boxes come from the
    host (`guess.guess_inputs`), the rest is one program per robot and layout.

    The program computes one start, and runs once per start: a vmapped batch would round
    start i's IK by the batch's size (XLA vectorises a batch of 500 otherwise than one of 16),
    and then the first K starts of a search would be the starts of a K-start search only to
    their last bits, and end in other minima. One by one, start i's guess is the same bits in
    every search of the same seed (issue 12). Measured on the paper case, 2-core EPYC: 500
    starts in 3.4 s after the program's load, against 1.0 s as one batch."""
    args = (problem, guess.guess_inputs(problem), key)
    ctrl, ok = [], []
    for i in range(n):
        one = args + (np.int32(i),)
        c, k = programs.call("initial_guess", _initial_guess, one, (strategy, dtype))
        ctrl.append(c)
        ok.append(k)
    return jnp.concatenate(ctrl), jnp.sum(jnp.stack(ok))


@functools.partial(jax.jit, static_argnames=("strategy", "dtype"))
def _initial_guess(problem, inputs, key, index, strategy, dtype):
    return guess.initial_guesses(problem, key, index[None], strategy, jnp.dtype(dtype), inputs)


# The compiled search takes the Problem as a traced pytree: its gait numbers (stride, width,
# step time, limits, spline bases) are arguments, so one program serves every case of a sweep
# with the same robot and layout (`problem.Layout`), and the persistent cache serves the next run.


def lanes_of(problems, index) -> P.Problem:
    """The per-lane problem (every gait leaf with a leading lane axis) of lanes whose case is
    problems[index[i]]; all of one robot and layout. numpy, on the host."""
    gaits = [problems[i].gait for i in index]
    gait = jax.tree.map(lambda *a: np.stack([np.asarray(x) for x in a]), *gaits)
    return P.Problem(problems[0].robot, problems[0].layout, gait)


def start_all(lanes, x0, settings, multipliers=None):
    """The solver state of every lane before its first step (the one vmap of the search):
    lanes is the per-lane problem (`lanes_of`), x0 (B, n) the lanes' starts; `multipliers`
    (lam_eq (B, m_eq), lam_in (B, m_in), mu (B,)) warm-start each lane at a point another run
    or solver ended on (`solver.init`). This and the other programs of the search run as
    stored traced programs (`programs.call`)."""
    if multipliers is None:
        return programs.call("start_all", _start_all, (lanes, x0), (settings,))
    return programs.call("warm_start_all", _warm_start_all, (lanes, x0, multipliers), (settings,))


@functools.partial(jax.jit, static_argnames=("settings",))
def _start_all(lanes, x0, settings):
    return jax.vmap(lambda p, x: S.init(_model(p, x.dtype), x, settings))(lanes, x0)


@functools.partial(jax.jit, static_argnames=("settings",))
def _warm_start_all(lanes, x0, multipliers, settings):
    return jax.vmap(lambda p, x, m: S.init(_model(p, x.dtype), x, settings, m))(
        lanes, x0, multipliers
    )


def resume_all(lanes, state, until, settings):
    """Run every lane until it is done or has used until[i] linearisations (until: (B,)).

    On CPU the lanes run one after the other (`jax.lax.map`), each in its own loop: every lane
    runs the same compiled program of one start, so a start's arithmetic is the same in any lane
    of any pool on any device, and a lane that is done computes nothing while the others go on.
    Under vmap the lanes of one program are rounded together (XLA's vectorised loops, blocked
    matrix products and fused multiply-adds depend on the batch shape: the paper layout's first
    step differed by 2e-5 between pools of 4 and 8 lanes, and its starts ended in other minima)
    and run in lockstep until the slowest is through; per lane and linearisation it was slower
    (results/bench/trip.json: 20.3 ms against 17.4 ms one by one, 64 lanes). Elsewhere (GPU) one
    vmap, whose width is what the device is for."""
    return programs.call("resume_all", _resume_all, (lanes, state, until), (settings,))


@functools.partial(jax.jit, static_argnames=("settings",))
def _resume_all(lanes, state, until, settings):
    def one(p, st, u):
        return S.resume(_model(p, st.x.dtype), st, u, settings)

    if lanes_in_lockstep():
        return jax.vmap(one)(lanes, state, until)
    return jax.lax.map(lambda a: one(*a), (lanes, state, until))


def lanes_in_lockstep() -> bool:
    """Whether `resume_all` runs a block's lanes as one vmap (GPU) rather than one by one."""
    return jax.default_backend() != "cpu"


def _model(problem, dtype):
    return P.nlp_model(problem.astype(dtype))


def refill(state, fresh, take):
    """Lanes where take (B,) is set get `fresh`'s state (a new start), the others keep theirs."""
    return programs.call("refill", _refill, (state, fresh, take))


@jax.jit
def _refill(state, fresh, take):
    def pick(a, b):
        return jnp.where(take.reshape((-1,) + (1,) * (a.ndim - 1)), b, a)

    return jax.tree.map(pick, state, fresh)


# This process's devices each hold a block of the lanes and run the one-device programs above on
# it: the same compiled arithmetic wherever a block runs, so the device a block lands on, and how
# many devices there are, change nothing that one device with blocks of that size would not.
# The calls are dispatched to every device before any is waited for, so the devices solve at
# once. (A shard_map of the lane axis over the devices, tried first, compiles a partitioned
# program whose arithmetic is not the one-device program's: 2 forced host devices of 4 lanes
# each ended the same 8 starts up to 1.1 apart in x after 150 linearisations.)


def _blocks(tree, devices) -> list:
    """A host pytree of lane-batched arrays cut into one block of lanes per device, each put on
    its device."""
    size = len(jax.tree.leaves(tree)[0]) // len(devices)

    def block(k):
        return jax.tree.map(lambda a: np.asarray(a)[k * size : (k + 1) * size], tree)

    return [jax.device_put(block(k), d) for k, d in enumerate(devices)]


def _host(blocks, field) -> np.ndarray:
    """One field of every block's state, joined on the host in lane order."""
    return np.concatenate([np.asarray(field(b)) for b in blocks])


CHUNK_EVALS = 40  # evaluations per start between progress reports (and lane refills)
POOL = 64  # lanes per device of the batched solve: a lane whose start is done takes the next start
# no device gets fewer: as one vmap (GPU), a block of 2 lanes rounded otherwise than blocks of 4
# or more (measured on CPU, when its lanes were a vmap too; now each runs alone there)
MIN_LANES = 4
PROGRESS = "progress.npz"  # a case's starts finished so far, until its run.json is written
KEEP_EVERY_S = 60.0  # s between two writes of a case's finished starts (`CaseJob.keep`)


class Progress:
    """One status line: evaluations used, starts finished, certified and failed so far."""

    def __init__(self, n: int, max_evals: int, stream=None):
        self.n, self.max_evals = n, max_evals
        self.stream = stream or sys.stdout
        self.tty = self.stream.isatty()
        self.t0 = time.perf_counter()

    def update(self, evals, done, certified, failed, final=False):
        frac = 1.0 if final else float(np.mean(np.where(done, 1.0, evals / self.max_evals)))
        bar = "#" * int(24 * frac) + "." * (24 - int(24 * frac))
        line = (
            f"  [{bar}] evaluations {int(evals.max())}/{self.max_evals}"
            f"  finished {int(done.sum())}/{self.n}"
            f" (passed the solver's test {int(certified.sum())},"
            f" failed {int(failed.sum())})  {time.perf_counter() - self.t0:.0f} s"
        )
        if self.tty:
            self.stream.write("\r" + line + ("\n" if final else ""))
        elif final or time.perf_counter() - getattr(self, "last", 0.0) > 30:
            self.stream.write(line + "\n")  # a log file gets a line every 30 s
            self.last = time.perf_counter()
        self.stream.flush()


def assess(problem, ctrl):
    """Exact cost (dense grid) and per-group violations (via points and dense grid), float64."""
    return programs.call("assess", _assess, (problem, ctrl))


@jax.jit
def _assess(problem, ctrl):
    problem = problem.astype(ctrl.dtype)
    return (
        P.exact_cost(problem, ctrl),
        P.violations(problem, ctrl),
        P.violations(problem, ctrl, problem.dense_basis),
    )


class SearchResult(NamedTuple):
    ctrl: np.ndarray  # (S, 12, Np)
    init_ctrl: np.ndarray
    cost: np.ndarray  # (S,) exact J, NaN where failed
    violation: dict  # group -> (S,) own unit, at the via points
    dense_violation: dict  # group -> (S,) between the via points too
    max_violation: np.ndarray  # (S,)
    converged: np.ndarray  # (S,) bool: certified local minimum (certify.certify)
    failed: np.ndarray
    certificate: Certificate  # (S,) each field
    stopped_on_test: np.ndarray  # (S,) bool: the solver ended on its own certificate test
    solver: S.Result
    n_ik_ok: int
    compile_s: float
    solve_s: float
    pool: dict | None = None  # run_pool's account: lanes, devices, evaluations used and computed


class _Given:
    """A pool job of given starts (`solve_pool`): its result is kept."""

    def __init__(self, problem, x0):
        self.problem, self.x0, self.n = problem, x0, int(x0.shape[0])
        self.dtype = np.asarray(x0).dtype
        self.result = None

    def ready(self):
        return True

    def begin(self):
        return self.x0

    def finish(self, result, compile_s, solve_s):
        self.result = (result, compile_s, solve_s)


def solve_pool(problem, x0, settings, *, pool=POOL, log=print, progress=True):
    """Solve every start of x0 (N, n) of one problem in a pool of `pool` lanes (`run_pool`).

    Returns (S.Result with a leading axis N, compile seconds, solve seconds)."""
    job = _Given(problem, x0)
    run_pool([job], settings, pool=pool, log=log, progress=progress)
    return job.result


def run_pool(jobs, settings, *, pool=POOL, log=print, progress=True, hosts=None) -> dict:
    """Solve the starts of every job in lanes of one compiled, vmapped solve, on every device of
    every process of the run.

    A lane holds one (job, start) pair and its job's gait (the lanes' problem has a lane axis:
    `lanes_of`), so the lanes of one program can solve several cases at once. A batch would run
    until its slowest lane is done, and the walking starts need 160 to 1000 linearisations
    (median 550): rather than carry finished starts to the end, every CHUNK_EVALS
    linearisations the lanes whose start is done (certified, failed or out of budget) take the
    next unstarted start, of the same job or of the next. Shapes never change (one compile),
    and a start never sees another (each lane is elementwise). On CPU nor does its rounding
    depend on its lane or on the number of lanes: each lane runs the one-start program on its
    own (`resume_all`), so a start ends bit for bit the same in any lane of any pool, on any
    device, in any process (tested on the small layout across pools of 4, 8 and 12, two devices
    and two processes; results/bench/pool for the paper's). On GPU the lanes are one vmap.

    ``pool``: lanes per device (at most; fewer where the jobs have fewer starts, but not fewer
    than MIN_LANES). Each device of this process runs its block of lanes (`_blocks`), and with
    several processes (`runtime.start_processes`) each process its own blocks: the lanes are
    numbered across the processes, every process keeps the same book of which lane holds which
    start (the lanes' progress is exchanged every chunk, `runtime.Hosts`), and the main process
    alone makes the jobs' starts (``begin``, shared with the others) and writes their files.

    jobs: all of one robot and layout, each with ``problem``, ``n`` (its starts), ``dtype``
    (its starts'), ``ready()`` (may its starts be admitted now: a case whose warm starts wait
    for a finished case), ``begin()`` -> x0 (n, n_free), called on the main process when its
    first start is admitted, and ``finish(S.Result, compile_s, solve_s)``, called on every
    process as soon as its last start is done (its files are written there, while the other
    jobs wait). A job that is not ready is admitted anyway once every job before it has
    finished. Optionally (`CaseJob`), ``keep(done, results, solve_s)``, called on the main
    process at most every KEEP_EVERY_S with the job's starts finished so far, and
    ``saved(x0)`` -> (done, results, solve_s) or None, asked on the main process when the job
    begins: the starts an interrupted run kept are recorded as they were, not solved again.

    ``hosts``: the processes' exchanges (default `runtime.Hosts()`; the tests pass threads).

    Returns {"compile_s", "lanes" (all processes'), "devices", "processes", "evaluations_used"
    (linearisations of the lanes' own starts), "evaluations_computed" (on CPU the same: a lane
    that is done or idle computes nothing; on GPU, per device, its lanes times the trips its
    block made, as a vmapped block runs in lockstep until its slowest lane is through)}.
    """
    hosts = hosts or Hosts()
    problems = [j.problem for j in jobs]
    total = sum(j.n for j in jobs)
    # no more devices than hold MIN_LANES starts each: every device used loads the programs
    devices = jax.local_devices()[: max(1, -(-total // (MIN_LANES * hosts.count)))]
    n_dev = len(devices)
    per_device = min(pool, max(MIN_LANES, -(-total // (n_dev * hosts.count))))
    b_local = per_device * n_dev
    b = b_local * hosts.count  # every process's lanes; this one's: mine
    mine = slice(hosts.index * b_local, (hosts.index + 1) * b_local)
    x0s: list = [None] * len(jobs)
    out: list = [None] * len(jobs)
    offsets = np.cumsum([0] + [j.n for j in jobs])  # job j's starts: flat offsets[j] ...
    recorded = np.zeros(total, bool)  # per start of every job, flat: for the progress line
    evals, conv, fail = np.zeros(total, int), np.zeros(total, bool), np.zeros(total, bool)
    finished = [False] * len(jobs)
    began = [0.0] * len(jobs)
    before = [0.0] * len(jobs)  # solve seconds an interrupted earlier run spent on the job
    kept = [time.perf_counter()] * len(jobs)  # when its finished starts were last kept
    lane_job = np.full(b, -1)  # the job and the start in each lane, -1 when idle
    lane_start = np.full(b, -1)
    queue = [0, 0]  # the next (job, start) to admit

    def restore(j):
        """Job j's starts finished by an earlier, interrupted run (`job.saved`), as recorded."""
        saved = getattr(jobs[j], "saved", None)
        got = saved(x0s[j]) if saved is not None and hosts.main else None
        done = hosts.share(np.zeros(jobs[j].n, bool) if got is None else got[0])
        if not done.any():
            return
        f = offsets[j] + np.flatnonzero(done)
        recorded[f] = True  # every process's book; the results themselves on the main one
        if got is not None:
            out[j], before[j] = got[1], got[2]
            evals[f], conv[f] = out[j]["n_evals"][done], out[j]["converged"][done]
            fail[f] = out[j]["failed"][done]

    def next_start():
        """The next (job, start) to admit; None when none is left or the next job is not
        ready. Starts recorded already (restored) are passed over."""
        while True:
            while queue[0] < len(jobs) and queue[1] >= jobs[queue[0]].n:
                queue[0], queue[1] = queue[0] + 1, 0
            j = queue[0]
            if j == len(jobs):
                return None
            if x0s[j] is None:
                ready = all(finished[:j]) or bool(
                    hosts.share(np.asarray(jobs[j].ready() if hosts.main else False))
                )
                if not ready:
                    return None
                blank = np.zeros((jobs[j].n, problems[j].n_free), jobs[j].dtype)
                x0s[j] = hosts.share(np.asarray(jobs[j].begin()) if hosts.main else blank)
                began[j] = time.perf_counter()
                restore(j)
            i = queue[1]
            queue[1] += 1
            if not recorded[offsets[j] + i]:
                return j, i

    def admit(free):
        picks = []
        for lane in free:
            pick = next_start()
            if pick is None:
                break
            picks.append((lane, *pick))
        return picks

    def fresh(picks):  # this process's lanes' problems and starts, the picks' rows set
        job = np.zeros(b, int)
        dtype = next(x for x in x0s if x is not None).dtype
        x0 = np.zeros((b, problems[0].n_free), dtype)
        for lane, j, i in picks:
            job[lane], x0[lane] = j, x0s[j][i]
            lane_job[lane], lane_start[lane] = j, i
        return _blocks((lanes_of(problems, job[mine]), x0[mine]), devices)

    t1 = time.perf_counter()
    first = fresh(admit(range(b)))
    zero = _blocks(np.zeros(b_local, np.int32), devices)

    def load(k):
        """Device k's programs: a call that runs no step compiles the solve (and fills jit's
        cache, which .lower().compile() does not, so that later calls reuse the program)."""
        lanes, x0 = first[k]
        h = (lanes, start_all(lanes, x0, settings))
        jax.block_until_ready(resume_all(*h, zero[k], settings))
        jax.block_until_ready(refill(h, h, zero[k] > 0))
        return h

    # each device loads its own copy of the executables, from the persistent cache where it has
    # them: side by side in threads (XLA's compile and load let go of the GIL)
    with ThreadPoolExecutor(n_dev) as threads:
        held = list(threads.map(load, range(n_dev)))
    compile_s = time.perf_counter() - t1
    where = f"{n_dev} device{'s' * (n_dev > 1)}" + (
        f" in each of {hosts.count} processes" if hosts.count > 1 else ""
    )
    stored = ", ".join(f"{v} {k}" for k, v in programs.counts.items())
    log(
        f"  compiled the batched solve in {compile_s:.1f} s (stored programs so far: {stored}); "
        f"solving in {b} lanes ({where})..."
    )
    began = [max(t, t1 + compile_s) for t in began]  # a job's solve time leaves the compile out
    bar = Progress(total, settings.max_evals) if progress and hosts.main else None
    paid = False  # the first job to finish carries the compile time
    used = computed = 0
    n_evals = hosts.gather(_host(held, lambda h: h[1].n_evals)).reshape(b)  # then kept here
    while not all(finished):
        active = lane_job >= 0
        until = np.where(active, n_evals + CHUNK_EVALS, n_evals).astype(np.int32)
        held = [  # every device's call dispatched before any is waited for
            (lanes, resume_all(lanes, state, u, settings))
            for (lanes, state), u in zip(held, _blocks(until[mine], devices))
        ]
        jax.block_until_ready(held)
        now, done = (
            a.reshape(b)
            for a in hosts.gather(
                (_host(held, lambda h: h[1].n_evals), _host(held, lambda h: h[1].done))
            )
        )
        step, n_evals = now - n_evals, now
        used += int(step.sum())
        if lanes_in_lockstep():  # a device's block runs until its slowest lane is through
            computed += per_device * int(step.reshape(-1, per_device).max(1).sum())
        else:
            computed += int(step.sum())
        done = done & active
        if done.any():  # copy results off the devices only when a lane has finished
            blocks = [S.result(state) for _, state in held]
            local = {k: _host(blocks, lambda r, k=k: getattr(r, k)) for k in S.Result._fields}
            res = {k: v.reshape((b,) + v.shape[2:]) for k, v in hosts.gather(local).items()}
            for lane in np.flatnonzero(done):
                j, i = lane_job[lane], lane_start[lane]
                if out[j] is None:
                    out[j] = {
                        k: np.zeros((jobs[j].n,) + v.shape[1:], v.dtype) for k, v in res.items()
                    }
                for k, v in res.items():
                    out[j][k][i] = v[lane]
                f = offsets[j] + i
                recorded[f], evals[f] = True, res["n_evals"][lane]
                conv[f], fail[f] = res["converged"][lane], res["failed"][lane]
                lane_job[lane] = lane_start[lane] = -1
        for j in range(len(jobs)):
            if finished[j] or x0s[j] is None:
                continue
            solve_s = time.perf_counter() - began[j] + before[j]
            mine_done = recorded[offsets[j] : offsets[j + 1]]
            if mine_done.all():
                finished[j] = True
                result = (  # None only where a process other than the main one restored all
                    None
                    if out[j] is None
                    else S.Result(**{k: jnp.asarray(v) for k, v in out[j].items()})
                )
                jobs[j].finish(result, 0.0 if paid else compile_s, solve_s)
                paid = True
            elif (
                hosts.main
                and out[j] is not None
                and hasattr(jobs[j], "keep")
                and time.perf_counter() - kept[j] >= KEEP_EVERY_S
            ):  # an interrupted run resumes from the starts finished so far
                jobs[j].keep(mine_done.copy(), out[j], solve_s)
                kept[j] = time.perf_counter()
        picks = admit(np.flatnonzero(lane_job < 0))
        if picks:
            take = np.zeros(b, bool)
            take[[lane for lane, _, _ in picks]] = True
            held = [
                refill(h, (new_lanes, start_all(new_lanes, x0, settings)), t)
                for h, (new_lanes, x0), t in zip(held, fresh(picks), _blocks(take[mine], devices))
            ]
            n_evals = now = np.where(take, 0, now)  # a new start has made no linearisation yet
        if bar is not None:
            shown, running = evals.copy(), lane_job >= 0  # finished starts, then running ones
            shown[offsets[lane_job[running]] + lane_start[running]] = now[running]
            bar.update(shown, recorded, conv, fail, final=all(finished))
    if computed:
        log(
            f"  {used} linearisations of {computed} computed by the {b} lanes were the starts' "
            f"own ({100 * used / computed:.0f} %)"
        )
    return {
        "compile_s": compile_s,
        "lanes": b,
        "devices": n_dev * hosts.count,
        "processes": hosts.count,
        "evaluations_used": used,
        "evaluations_computed": computed,
    }


def global_search(
    problem: P.Problem,
    *,
    n_starts: int,
    seed: int,
    strategy: str,
    dtype: str = "float64",
    settings: S.Settings | None = None,
    log=print,
    progress: bool = True,
    warm_ctrl=None,
    pool: int = POOL,
) -> SearchResult:
    """Random starts -> guesses -> one vmapped augmented-Lagrangian solve -> float64 certificate.

    ``warm_ctrl`` (M, 12, Np), M <= n_starts, replaces the first M random guesses (warm starts,
    e.g. a neighbouring gait's optima); the batch keeps its static size n_starts.
    """
    settings = settings or settings_of(problem.case)
    init_ctrl, n_ok, x0 = starts_of(problem, n_starts, seed, strategy, dtype, warm_ctrl, log)
    job = _Given(problem, x0)
    stats = run_pool([job], settings, pool=pool, log=log, progress=progress)
    res, compile_s, solve_s = job.result
    return judge(problem, res, init_ctrl, n_ok, compile_s, solve_s, log)._replace(pool=stats)


def starts_of(problem, n_starts, seed, strategy, dtype, warm_ctrl=None, log=print):
    """The initial guesses of a search: (init_ctrl (N, 12, Np), IK count, x0 (N, n_free))."""
    key = jax.random.PRNGKey(seed)
    t0 = time.perf_counter()
    init_ctrl, n_ok = initial_guesses(problem, key, n_starts, strategy, dtype)
    if warm_ctrl is not None and len(warm_ctrl):
        m = min(len(warm_ctrl), n_starts)
        init_ctrl = init_ctrl.at[:m].set(jnp.asarray(warm_ctrl[:m], init_ctrl.dtype))
    x0 = problem.x_of(init_ctrl)
    log(
        f"  {strategy} guesses: {n_starts} starts ({int(n_ok)} solved the IK within "
        f"{guess.POSE_TRIES} random pelvis poses), {time.perf_counter() - t0:.1f} s"
    )
    return init_ctrl, n_ok, x0


def judge(problem, res, init_ctrl, n_ok, compile_s, solve_s, log=print) -> SearchResult:
    """The solver's final points of a search, assessed and certified in float64."""
    n_starts = int(res.x.shape[0])
    ctrl = problem.ctrl(res.x.astype(jnp.float64))
    cost, viol, dense = assess(problem, ctrl)
    viol = {k: np.asarray(v) for k, v in viol.items()}
    dense = {k: np.asarray(v) for k, v in dense.items()}
    max_v = np.max(np.stack(list(viol.values())), 0)
    c = problem.case.solver
    t3 = time.perf_counter()
    cert, lam_eq, lam_in = certify_kkt_point(
        problem, res.x, res.lam_eq, res.lam_in, tol=c.tol, stat_tol=c.stat_tol, comp_tol=c.comp_tol
    )
    log(
        f"  certified {int(cert.certified.sum())} of {n_starts} starts in float64 "
        f"({time.perf_counter() - t3:.1f} s)"
    )
    failed = np.asarray(res.failed) | ~np.isfinite(np.asarray(cost))
    # Converged: certified in float64 by the same rule any outside solver is judged by.
    converged = ~failed & np.asarray(cert.certified)
    cost = np.where(failed, np.nan, np.asarray(cost))
    return SearchResult(
        np.asarray(ctrl),
        np.asarray(init_ctrl, np.float64),
        cost,
        viol,
        dense,
        max_v,
        converged,
        failed,
        cert,
        np.asarray(res.converged),
        res._replace(lam_eq=lam_eq, lam_in=lam_in),
        int(n_ok),
        compile_s,
        solve_s,
    )


def best_trajectory(problem: P.Problem, ctrl) -> dict:
    """best.npz arrays for one control-point set (12, Np), on the dense grid."""
    from jaxwalk.dynamics import stance_dynamics
    from jaxwalk.spline import evaluate

    ctrl = jnp.asarray(ctrl, jnp.float64)
    q, qd, qdd = evaluate(ctrl, problem.dense_basis)
    out = stance_dynamics(problem.robot, q, qd, qdd, P.STANCE)
    ev = P.evaluate(problem, ctrl, problem.dense_basis)
    corners = np.stack([np.stack([np.asarray(c) for c in p], -1) for p in ev.corners], 1)
    c = problem.case
    x0, x1 = sorted(c.swing_x())
    fx = np.linspace(x0 - 0.2, x1 + 0.2, 801)
    fz = np.asarray(
        P.virtual_floor(problem, jnp.asarray(fx), jnp.full_like(jnp.asarray(fx), -c.width))
    )
    return {
        "t": problem.dense_t,
        "qpos": out.qpos,
        "qvel": out.qvel,
        "qacc": out.qacc,
        "tau": out.tau,
        "wrench": out.wrench,
        "zmp": out.zmp,
        "com": out.com,
        "cost": P.energy(ev, problem.dense_t),
        "swing_sole": np.stack([np.asarray(x) for x in ev.swing_pos], -1),
        "swing_corners": corners,
        "floor_x": fx,
        "floor_z": fz,
        "leg_dofs": problem.robot.leg_dofs,
        "ctrl": ctrl,
    }


# Config keys a warm-start source may differ in (everything else must match, so that its
# control points have the same shape and meaning).
_GAIT_KEYS = ("name", "stride", "width", "step_time", "seed", "n_starts", "warm_starts")


def warm_start_source(case: CaseConfig, out: Path) -> tuple[str | None, np.ndarray | None]:
    """The nearest complete neighbour of ``case`` in the sweep folder ``out`` and its best
    converged solutions (up to ``case.warm_starts``, cheapest first).

    Neighbours are the case folders whose config differs only in the gait (stride, width, step
    time), seed and start counts, with at least one converged start; distance is measured in
    units of 0.1 m of stride, 0.05 m of width and 0.2 s of step time.

    Returns:
        (case name, ctrl (M, 12, Np)) or (None, None) when there is none.
    """
    if case.warm_starts <= 0 or not out.is_dir():
        return None, None
    mine = {k: v for k, v in case.to_dict().items() if k not in _GAIT_KEYS}
    best: tuple[float, str] | None = None
    for folder in sorted(out.iterdir()):
        if folder.name == case.name or not records.case_complete(folder):
            continue
        run = records.read_run(folder)
        cfg = run["config"]
        if {k: v for k, v in cfg.items() if k not in _GAIT_KEYS} != mine:
            continue
        if not run["summary"]["n_converged"]:
            continue
        d = (
            abs(cfg["stride"] - case.stride) / 0.1
            + abs(cfg["width"] - case.width) / 0.05
            + abs(cfg["step_time"] - case.step_time) / 0.2
        )
        if best is None or d < best[0]:
            best = (d, folder.name)
    if best is None:
        return None, None
    sol = io.read_npz(out / best[1] / "solutions.npz")
    ok = np.flatnonzero(np.asarray(sol["converged"], bool))
    order = ok[np.argsort(np.asarray(sol["cost"])[ok])]
    return best[1], np.asarray(sol["ctrl"])[order[: case.warm_starts]]


def _versions() -> dict:
    """Which code and which machine made a result (run.json ``versions``)."""
    from importlib.metadata import version

    return {
        "jaxwalk": version("jaxwalk"),
        "jax": jax.__version__,
        "jaxlib": version("jaxlib"),
        "mujoco": mujoco.__version__,
        "numpy": np.__version__,
        "python": sys.version.split()[0],
        "commit": _git_commit(),
        "machine": _machine(),
    }


@functools.cache
def _machine() -> dict:
    """CPU model and the vector ISA XLA may use, jax backend and devices, XLA flags."""
    import os
    import platform

    model, flags = platform.processor() or platform.machine(), set()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            key, _, value = line.partition(":")
            if key.strip() == "model name":
                model = value.strip()
            elif key.strip() == "flags":
                flags = set(value.split())
                break
    except OSError:
        pass
    isa = [
        f
        for f in ("sse4_2", "avx", "avx2", "fma", "avx512f", "avx512_bf16", "amx_tile")
        if f in flags
    ]
    return {
        "cpu": model,
        "arch": platform.machine(),
        "isa": isa,
        "cores": usable_cores(),
        "backend": jax.default_backend(),
        "devices": [str(d) for d in jax.devices()],  # every process's
        "processes": jax.process_count(),
        "xla_flags": os.environ.get("XLA_FLAGS", ""),
    }


@functools.cache
def _git_commit() -> str | None:
    """The checkout's commit, '+' if it has uncommitted changes to tracked files (None outside a
    git checkout): which code made a result. Read once per process, when a sweep starts, so
    that a commit made while a sweep runs is not credited with its results."""
    import subprocess

    here = Path(__file__).resolve().parent
    try:
        run = lambda *a: subprocess.run(  # noqa: E731
            ["git", *a], cwd=here, capture_output=True, text=True, timeout=10, check=True
        ).stdout.strip()
        head = run("rev-parse", "HEAD")
        dirty = bool(run("status", "--porcelain", "--untracked-files=no"))
    except (OSError, subprocess.SubprocessError):
        return None
    return head + ("+" if dirty else "")


def run_case(
    case: CaseConfig,
    out: Path,
    *,
    config_path=None,
    log=print,
    progress: bool = True,
    problem: P.Problem | None = None,
) -> dict:
    """One case: search, assess, re-check with MuJoCo C, write the case folder.

    ``problem``: the case's `prepare`d problem; prepared here when not given. The compiled
    programs are keyed on its robot and layout, not on the case: every case of a sweep with the
    same robot, Np, via points, cost samples and dtype runs the same programs."""
    job = CaseJob(case, out, problem or prepare(case, config_path), log=log)
    run_pool([job], settings_of(case), log=log, progress=progress)
    return job.run


class CaseJob:
    """One case of a sweep as a job of `run_pool`: its guesses when its first start is
    admitted (warm starts from the cases complete by then), its files as soon as its last
    start is done."""

    def __init__(self, case: CaseConfig, out: Path, problem: P.Problem, *, log=print):
        self.case, self.out, self.problem, self.log = case, out, problem, log
        self.n, self.dtype = case.n_starts, np.dtype(case.solver.dtype)
        self.main = Hosts().main  # the main process judges the starts and writes the files
        self.run = None  # run.json's record, on the main process
        self._warm = None  # (source, ctrl) found by `ready`, taken by `begin`
        self.resumed_s = 0.0  # solve seconds of an interrupted earlier run (`saved`)

    def ready(self) -> bool:
        """Whether its starts may be admitted: no warm starts, or a case to take them from."""
        if self.case.warm_starts <= 0:
            return True
        self._warm = warm_start_source(self.case, self.out)
        return self._warm[0] is not None

    def begin(self):
        case, log = self.case, self.log
        self.t_start = time.perf_counter()
        robot = self.problem.robot
        x0, x1 = case.swing_x()
        gait = (
            f"stride {case.stride} m"
            if case.periodic
            else f"fixed-configuration step, swing sole from x = {x0} m to {x1} m"
        )
        log(
            f"case {case.name}: {robot.name} ({robot.mass:.1f} kg), {gait}, width "
            f"{case.width} m, step {case.step_time} s, Np {case.n_ctrl}, {case.n_via} via "
            f"points, {case.n_starts} starts, init {case.init}, {case.solver.dtype}"
        )
        self.source, warm_ctrl = self._warm or warm_start_source(case, self.out)
        self.n_warm = 0 if warm_ctrl is None else min(len(warm_ctrl), case.n_starts)
        if self.n_warm:
            log(f"  warm start: {self.n_warm} starts from the best solutions of case {self.source}")
        self.init_ctrl, self.n_ok, x0 = starts_of(
            self.problem, case.n_starts, case.seed, case.init, case.solver.dtype, warm_ctrl, log
        )
        self.x0 = np.asarray(x0)
        return x0

    @property
    def progress_path(self) -> Path:
        return self.out / self.case.name / PROGRESS

    def keep(self, done, results, solve_s) -> None:
        """Write the starts finished so far (done (n,) bool, results: S.Result's fields (n, ...))
        to the case's progress file, atomically, for `saved` to take up after an interruption."""
        self.progress_path.parent.mkdir(parents=True, exist_ok=True)
        io.write_npz(
            self.progress_path,
            x0=self.x0,
            done=done,
            solve_s=solve_s,
            dtypes=np.array([f"{k}:{v.dtype.str}" for k, v in results.items()]),
            **{f"result_{k}": v for k, v in results.items()},
        )

    def saved(self, x0):
        """(done (n,) bool, results, solve seconds) from the progress file of an interrupted
        run of this case, or None: no file, or one that cannot be read or was made from other
        starts (then every start is solved again). Each start's result does not depend on the
        lane or the pool it ran in, so the resumed case ends as an uninterrupted one would."""
        path = self.progress_path
        if not path.is_file():
            return None
        try:
            d = io.read_npz(path, ("x0", "done", "solve_s", "dtypes"))
            dtypes = dict(str(t).split(":") for t in d["dtypes"])
            results = {k: d[f"result_{k}"].astype(dtypes[k]) for k in S.Result._fields}
        except (io.InputError, KeyError, ValueError) as e:
            self.log(f"  {path}: cannot be read ({e}); every start is solved again")
            return None
        x0 = np.asarray(x0)
        if d["x0"].shape != x0.shape or d["x0"].astype(x0.dtype).tobytes() != x0.tobytes():
            self.log(f"  {path}: made from other starts; every start is solved again")
            return None
        done = d["done"].astype(bool)
        self.log(f"  resumed: {int(done.sum())} of {self.n} starts finished by an earlier run")
        self.resumed_s = float(d["solve_s"])  # counted into the case's wall time too
        return done, results, self.resumed_s

    def finish(self, res, compile_s, solve_s):
        if not self.main:
            return
        case, problem, log = self.case, self.problem, self.log
        log(f"case {case.name}: its last start is done")
        r = judge(problem, res, self.init_ctrl, self.n_ok, compile_s, solve_s, log)
        t_start = self.t_start - self.resumed_s  # an interrupted run's solving included
        self.run = _write_case(case, self.out, problem, r, self.n_warm, self.source, t_start, log)
        self.progress_path.unlink(missing_ok=True)  # run.json, written before, marks it complete


def _write_case(case, out, problem, r, n_warm, source, t_start, log) -> dict:
    """Best start, MuJoCo C re-check, the case folder's files (run.json last), the report."""
    robot = problem.robot
    n_conv = int(r.converged.sum())
    best = int(np.nanargmin(np.where(r.converged, r.cost, np.nan))) if n_conv else -1
    log(
        f"  solved in {r.solve_s:.1f} s: {n_conv}/{case.n_starts} converged, "
        f"{int(r.failed.sum())} failed" + (f", best {r.cost[best]:.2f} J" if n_conv else "")
    )
    origin = np.array(["warm"] * n_warm + [case.init] * (case.n_starts - n_warm))
    folder = out / case.name
    folder.mkdir(parents=True, exist_ok=True)
    # The best start, or if none converged the least infeasible one (marked as not converged).
    pick = best if n_conv else int(np.nanargmin(np.where(r.failed, np.nan, r.max_violation)))
    traj = best_trajectory(problem, r.ctrl[pick])
    check = verify_best(robot, traj, constraints=case.constraints)
    log(
        f"  MuJoCo C re-check of the {'best' if n_conv else 'least infeasible'} start: "
        f"rule {check['consistency_rule_max_rel']:.1e}, cost {check['cost_from_mj_inverse']:.3f} J "
        f"vs {float(traj['cost']):.3f} J"
    )
    _write_solutions(folder / "solutions.npz", r, origin)
    io.write_npz(folder / "best.npz", **traj)
    summary = _summary(case, problem, r, best, pick, origin, n_warm, source)
    summary["verification"] = {k: v for k, v in check.items() if not k.endswith("_c")}
    run = _run_record(case, robot, r, summary, wall=time.perf_counter() - t_start)
    records.write_run(folder, run)  # last: marks the case complete
    from jaxwalk.report import report_case

    report_case(folder)
    log(f"  wrote {folder} in {run['timing']['wall_s']:.1f} s")
    return run


def _write_solutions(path: Path, r: SearchResult, origin: np.ndarray) -> None:
    """solutions.npz: every start's point, cost, certificate and counters (docs/results.md)."""
    io.write_npz(
        path,
        ctrl=r.ctrl,
        cost=r.cost,
        max_violation=r.max_violation,
        converged=r.converged,
        iterations=np.asarray(r.solver.n_inner),
        init_ctrl=r.init_ctrl,
        init=origin,
        failed=r.failed,
        evaluations=np.asarray(r.solver.n_evals),
        outer=np.asarray(r.solver.n_outer),
        stopped_on_test=r.stopped_on_test,
        stationarity=np.asarray(r.certificate.stationarity),
        complementarity=np.asarray(r.certificate.complementarity),
        lam_eq=np.asarray(r.solver.lam_eq),
        lam_in=np.asarray(r.solver.lam_in),
        **{f"violation_{k}": v for k, v in r.violation.items()},
    )


def _summary(
    case: CaseConfig, problem, r: SearchResult, best: int, pick: int, origin, n_warm: int, source
) -> dict:
    """run.json's ``summary`` (all but ``verification``): the converged starts, the best, how
    the starts stopped and the margins of the reported start ``pick``."""
    robot = problem.robot
    n_conv = int(r.converged.sum())
    best_margin = P.margins(problem, jnp.asarray(r.ctrl[pick]))  # one evaluation, every group
    margins = {
        g: {
            "max_violation": float(r.violation[g][pick]),
            "unit": P.GROUPS[g][1],
            "between_via_points": float(r.dense_violation[g][pick]),
            "min_margin": float(np.asarray(best_margin[g])),
        }
        for g in P.GROUPS
        if g in best_margin  # groups with rows: a fixed step leaves some swing groups out
    }
    conv = r.converged
    cost_c = r.cost[conv]
    x0, x1 = case.swing_x()
    advance = (x1 - x0) / 2  # m the body moves per step: the stride of a periodic one
    summary = {
        "n_converged": n_conv,
        "best_cost": float(r.cost[best]) if n_conv else None,
        "best_index": best,
        "cost_of_transport": (
            float(r.cost[best]) / (robot.mass * 9.81 * advance) if n_conv else None
        ),
        "versions": _versions(),
        "convergence": {
            case.init: {
                "n_starts": case.n_starts,
                "n_converged": n_conv,
                "rate": n_conv / case.n_starts,
                "best_cost": float(r.cost[best]) if n_conv else None,
            }
        },
        "converged_cost": (
            {
                "min": float(cost_c.min()),
                "median": float(np.median(cost_c)),
                "max": float(cost_c.max()),
            }
            if n_conv
            else None
        ),
        "warm_start": {
            "source": source if n_warm else None,
            "n_warm": n_warm,
            "n_warm_converged": int(r.converged[:n_warm].sum()),
            "n_random_converged": int(r.converged[n_warm:].sum()),
            "best_from": (str(origin[best]) if n_conv else None),
            "best_random_cost": (
                float(np.nanmin(np.where(r.converged[n_warm:], r.cost[n_warm:], np.nan)))
                if r.converged[n_warm:].any()
                else None
            ),
        },
        **records.stop_counts(
            {
                "stopped_on_test": r.stopped_on_test,
                "failed": r.failed,
                "evaluations": r.solver.n_evals,
                "outer": r.solver.n_outer,
            },
            case.to_dict()["solver"],
        ),
        "certificate_of_best": {
            k: float(np.asarray(getattr(r.certificate, k))[pick])
            for k in ("stationarity", "complementarity", "max_violation", "s_d", "s_c")
        },
        "ik_solved": r.n_ik_ok,
        "constraint_margins": margins,
        "trajectory_index": pick,
    }
    return summary


def _run_record(case: CaseConfig, robot, r: SearchResult, summary: dict, *, wall: float) -> dict:
    """run.json: the config, the robot as solved, the timing and the summary."""
    n_conv = int(r.converged.sum())
    run = {
        "config": {**case.to_dict(), "robot": _robot_of(case, robot)},
        "robot": {
            "mjcf": _rel(robot.mjcf_path),
            "stance_site": robot.sole["left"].name,
            "swing_site": robot.sole["right"].name,
            "leg_joints": list(robot.leg_joints),
            "mass": robot.mass,
            "speed_limit": robot.speed_limit.tolist(),
            "torque_limit": robot.torque_limit.tolist(),
            "angle_limit": robot.angle_limit.tolist(),
            "sole": {
                **dict(zip(("rear", "front", "half_width"), robot.sole_rect)),
                **({} if robot.sole_polygon is None else {"polygon": robot.sole_polygon.tolist()}),
            },
        },
        "timing": {
            "wall_s": wall,
            "compile_s": r.compile_s,
            "solve_s": r.solve_s,
            "iterations": {
                "outer": int(np.asarray(r.solver.n_outer).sum()),
                "inner": int(np.asarray(r.solver.n_inner).sum()),
                "evaluations": int(np.asarray(r.solver.n_evals).sum()),
                "evaluations_max": int(np.asarray(r.solver.n_evals).max()),
            },
            "per_start_s": wall / case.n_starts,
            "per_converged_s": wall / n_conv if n_conv else None,
            "device": str(jax.devices()[0]),
            "dtype": case.solver.dtype,
        },
        "summary": summary,
    }
    return run


def _rel(p: Path) -> str:
    """A path that resolves from anywhere on this machine: relative to the repository root
    where it lies inside it (results.md; the loaders resolve it against the root), else
    absolute."""
    from jaxwalk.robot import REPO

    p = Path(p).resolve()
    try:
        return str(p.relative_to(REPO))
    except ValueError:
        return str(p)


def _robot_of(case: CaseConfig, robot) -> str:
    """config.robot as run.json records it: a name under assets/ stays a name, a path becomes
    one that resolves from anywhere (`_rel`), whatever folder the sweep ran in."""
    from jaxwalk.robot import ASSETS

    named = (ASSETS / str(case.robot) / "robot.toml").resolve()
    return case.robot if robot.spec_path.resolve() == named else _rel(robot.spec_path)


def run_sweep(
    cases, out: Path, *, config_path=None, study: str | None = None, pool: int = POOL
) -> int:
    """Every case not yet complete; Ctrl-C leaves every finished case intact.

    ``out/sweep.json`` records the sweep (file, study kind, case names in order) so that
    ``jaxwalk report`` can rebuild the study's files; the study's files are written at the end.
    With several processes (`runtime.start_processes`) every one runs this with the same cases:
    the main process decides from its files which cases are still to solve, and it alone
    writes; the others lend their devices' lanes to the pools.
    """
    t0 = time.perf_counter()
    hosts = Hosts()
    say = print if hosts.main else (lambda *a, **k: None)
    if hosts.main:
        io.out_folder(out, create=False)
    _git_commit()  # the code this process runs, before anything can change the checkout
    complete = [records.case_complete(out / c.name) if hosts.main else False for c in cases]
    complete = [bool(c) for c in hosts.share(np.asarray(complete, bool))]
    # Every case is checked (against its robot, and its starts against the free memory) before
    # the first compiles, or anything is written: a bad last case must not cost the first one's
    # search.
    problems = {}
    for case, done in zip(cases, complete):
        if not done:
            problems[case.name] = prepare(case, config_path)
            check_memory(problems[case.name], config_path)
    record: records.SweepRecord = {
        "config_path": _rel(config_path) if config_path is not None else None,
        "study": study,
        "cases": [c.name for c in cases],
    }
    earlier = None  # a complete sweep run again solves nothing: its recorded wall time stays
    if hosts.main:
        if (out / "sweep.json").is_file():
            try:
                earlier = records.read_sweep(out).get("wall_s")
            except io.InputError:  # unreadable: rewritten here
                pass
        io.out_folder(out)
        records.write_sweep(out, record)
    pools: dict = {}  # the cases still to solve, by the program that solves them
    for case, done in zip(cases, complete):
        if done:
            say(f"case {case.name}: complete in {out / case.name}, skipped")
            if hosts.main:  # killed between run.json and removing it
                (out / case.name / PROGRESS).unlink(missing_ok=True)
            if hosts.main and not (out / case.name / "summary.md").is_file():  # killed reporting
                from jaxwalk.report import report_case

                report_case(out / case.name)
            continue
        p = problems[case.name]
        key = (p.robot, p.layout, settings_of(case), case.solver.dtype)
        pools.setdefault(key, []).append(CaseJob(case, out, p, log=say))
    # One pool per program: the lanes a case no longer needs take the next case's starts, and
    # each case's files are written as soon as its last start is done.
    shapes = [(robot, layout, dtype) for robot, layout, _, dtype in pools]
    for k, ((_, _, settings, _), jobs) in enumerate(pools.items()):
        if len(jobs) > 1:
            say(f"{len(jobs)} cases in one pool")
        run_pool(jobs, settings, pool=pool, log=say)
        if shapes[k] not in shapes[k + 1 :]:
            release_programs()
    if not hosts.main:
        return 0
    wall = time.perf_counter() - t0 if pools else earlier
    if wall is not None:
        records.write_sweep(out, {**record, "wall_s": wall})
    done = [out / c.name for c in cases if records.case_complete(out / c.name)]
    if len(done) > 1:  # the sweep's own table, one row per case (as `jaxwalk report` writes it)
        from jaxwalk.report import sweep_markdown

        io.write_text(out / "summary.md", sweep_markdown(done))
    if study is not None:
        from jaxwalk.studies import write_study

        for path in write_study(out):
            print(f"wrote {path}")
    return 0


def release_programs() -> None:
    """Let go of the compiled programs of a robot and layout that no later pool of the sweep
    runs: each layout's solve, certificate and assessment hold gigabytes of executables and
    their buffers, which otherwise stay with the process to its end (an Np study, one layout
    per Np, grew to 15.9 GB). A later pool of the same shapes loads them again from the disk."""
    programs.forget()
    gc.collect()
    _return_freed_memory()


def _return_freed_memory() -> None:
    """glibc keeps freed blocks of a large heap for later mallocs: hand them back to the
    system, so that the freed executables leave the process's RSS (a no-op elsewhere)."""
    try:
        ctypes.CDLL("libc.so.6").malloc_trim(0)
    except (OSError, AttributeError):
        pass


def bench_search(
    config="sweeps/paper.toml",
    starts=None,
    out="results/bench/search.json",
    against=None,
    pool=POOL,
    model_tol=None,
) -> dict:
    """Time a global search of a sweep's first case (its first `starts` starts) and tabulate every
    start: exact cost, certified or not, evaluations, stationarity. `against`: a solutions.npz of
    an earlier search of the same case and seed (another solver, another budget), whose first
    `starts` starts are the same starts (start i is drawn from the seed and i alone), shown side
    by side. `model_tol`: the solver's `model_tol` in place of the case's. Writes `out`
    (JSON) and a markdown table next to it."""
    from jaxwalk.config import load_sweep

    case = load_sweep(config, starts=starts)[0]
    case = dataclasses.replace(case, name="bench")
    if model_tol is not None:
        case = dataclasses.replace(
            case, solver=dataclasses.replace(case.solver, model_tol=float(model_tol))
        )
    problem = prepare(case, config)
    t = time.perf_counter()
    r = global_search(
        problem,
        n_starts=case.n_starts,
        seed=case.seed,
        strategy=case.init,
        dtype=case.solver.dtype,
        pool=pool,
    )
    wall = time.perf_counter() - t
    n, k = int(r.converged.sum()), case.n_starts
    evals = np.asarray(r.solver.n_evals)
    rows = [
        {
            "start": i,
            "cost_J": float(r.cost[i]),
            "certified": bool(r.converged[i]),
            "stopped_on_test": bool(r.stopped_on_test[i]),
            "evaluations": int(evals[i]),
            "stationarity": float(r.certificate.stationarity[i]),
            "complementarity": float(r.certificate.complementarity[i]),
            "max_violation": float(r.max_violation[i]),
        }
        for i in range(k)
    ]
    ref = None
    if against is not None:
        old = io.read_npz(against)
        ref = {"file": str(against), "certified": int(np.sum(old["converged"][:k]))}
        for i, row in enumerate(rows):
            row["against_cost_J"] = float(old["cost"][i])
            row["against_certified"] = bool(old["converged"][i])
    cert_cost = r.cost[r.converged]
    res = {
        "config": case.to_dict(),
        "n_starts": k,
        "pool": pool,  # lanes per device asked for; r.pool: what ran
        "lanes": r.pool["lanes"],
        "devices": r.pool["devices"],
        "evaluations_used": r.pool["evaluations_used"],
        "evaluations_computed": r.pool["evaluations_computed"],
        "evaluations_useful": r.pool["evaluations_used"] / r.pool["evaluations_computed"],
        "n_converged": n,
        "n_stopped_on_test": int(np.sum(r.stopped_on_test)),
        "best_certified_J": float(cert_cost.min()) if n else None,
        "wall_s": wall,
        "compile_s": r.compile_s,
        "solve_s": r.solve_s,
        "per_start_s": wall / k,
        "per_converged_s": wall / n if n else None,
        "cpu_s_per_start": wall * usable_cores() / k,
        "evaluations_median": float(np.median(evals)),
        "evaluations_median_certified": float(np.median(evals[r.converged])) if n else None,
        "evaluations_max": int(evals.max()),
        "device": str(jax.devices()[0]),
        "cores": usable_cores(),
        "versions": _versions(),
        "against": ref,
        "starts": rows,
        "paper_s_per_start": 1800.0,
    }
    Path(out).parent.mkdir(parents=True, exist_ok=True)
    io.write_json(out, res)
    md = _bench_search_md(res)
    io.write_text(Path(out).with_suffix(".md"), md)
    print(md)
    return res


def bench_pool(config="sweeps/paper.toml", starts=None, pools=(8, 16, 32, 64), out=Path("out")):
    """`bench_search` of the same starts once per pool size (lanes per device), one after the
    other in this process: wall, compile, evaluations used against computed and time per
    certified start of each, into out/pool.json, pool.md and pool.png (each size's own table in
    out/pool_L/search.md)."""
    out = Path(out)
    runs = [
        bench_search(config, starts, out / f"pool_{lanes}" / "search.json", pool=lanes)
        for lanes in pools
    ]
    keys = ("pool", "lanes", "devices", "n_starts", "n_converged", "best_certified_J", "wall_s")
    keys += ("compile_s", "solve_s", "per_converged_s", "evaluations_used")
    keys += ("evaluations_computed", "evaluations_useful")
    res = {
        "config": runs[0]["config"],
        "cores": usable_cores(),
        "device": runs[0]["device"],
        "versions": runs[0]["versions"],
        "runs": [{k: r[k] for k in keys} for r in runs],
    }
    io.write_json(out / "pool.json", res)
    lines = [
        f"# Pool sizes: the first {runs[0]['n_starts']} starts of case "
        f"'{runs[0]['config']['name']}' ({res['cores']} cores, {res['device']})",
        "",
        "| lanes per device | lanes | certified | best (J) | wall (s) | compile (s) | "
        "s per certified start | evaluations used / computed |",
        "| ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |",
    ]
    for r in res["runs"]:
        best = "-" if r["best_certified_J"] is None else f"{r['best_certified_J']:.3f}"
        per = "-" if r["per_converged_s"] is None else f"{r['per_converged_s']:.1f}"
        lines.append(
            f"| {r['pool']} | {r['lanes']} | {r['n_converged']}/{r['n_starts']} | {best} | "
            f"{r['wall_s']:.0f} | {r['compile_s']:.0f} | {per} | {r['evaluations_used']} / "
            f"{r['evaluations_computed']} ({100 * r['evaluations_useful']:.0f} %) |"
        )
    io.write_text(out / "pool.md", "\n".join(lines) + "\n")
    _pool_figure(res, out / "pool.png")
    print("\n".join(lines))
    return res


def _pool_figure(res: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    runs = [r for r in res["runs"] if r["per_converged_s"] is not None]
    fig, ax = plt.subplots(figsize=(6, 3.6))
    lanes = [r["lanes"] for r in runs]
    ax.plot(lanes, [r["per_converged_s"] for r in runs], "o-", color="C0")
    ax.set_xscale("log", base=2)
    ax.set_xticks(lanes, [str(n) for n in lanes])
    ax.set_xlabel("lanes")
    ax.set_ylabel("wall s per certified start", color="C0")
    ax.set_ylim(bottom=0)
    right = ax.twinx()
    right.plot(lanes, [100 * r["evaluations_useful"] for r in runs], "s--", color="C1")
    right.set_ylabel("evaluations useful (%)", color="C1")
    right.set_ylim(0, 105)
    ax.set_title(f"{runs[0]['n_starts']} starts, {res['cores']} cores, {res['device']}")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp.png")
    fig.savefig(tmp, dpi=120)
    plt.close(fig)
    tmp.replace(path)


def _bench_search_md(res: dict) -> str:
    ref = res["against"]
    c = res["config"]
    lines = [
        f"# Search benchmark: the first {res['n_starts']} starts of case '{c['name']}' "
        f"(seed {c['seed']}, init {c['init']}, budget {c['solver']['max_evals']} linearisations, "
        f"{res['pool']} lanes)",
        "",
        f"{res['n_converged']} of {res['n_starts']} certified; wall {res['wall_s']:.0f} s "
        f"(compile {res['compile_s']:.0f} s) on {res['cores']} cores, "
        f"{res['cpu_s_per_start']:.1f} CPU s per start"
        + (
            f", {res['per_converged_s']:.1f} s wall per certified start"
            if res["n_converged"]
            else ""
        )
        + ".",
        "",
    ]
    head = "| start | cost (J) | certified | evaluations | stationarity | complementarity |"
    sep = "| ---: | ---: | --- | ---: | ---: | ---: |"
    if ref:
        lines[2:2] = [f"Against: `{ref['file']}` (same starts), {ref['certified']} certified.", ""]
        head += " against: cost (J) | against: certified |"
        sep += " ---: | --- |"
    lines += [head, sep]
    for r in res["starts"]:
        line = (
            f"| {r['start']} | {r['cost_J']:.3f} | {'yes' if r['certified'] else 'no'} | "
            f"{r['evaluations']} | {r['stationarity']:.1e} | {r['complementarity']:.1e} |"
        )
        if ref:
            line += f" {r['against_cost_J']:.3f} | {'yes' if r['against_certified'] else 'no'} |"
        lines.append(line)
    return "\n".join(lines) + "\n"
