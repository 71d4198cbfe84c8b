"""The global search on a small problem: feasibility reached, results re-checked, files, resume."""

import dataclasses
import json
import threading

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from fakes import run_record

from jaxwalk import bench, io, programs, records, search
from jaxwalk.config import CaseConfig, ConfigError, Solver
from jaxwalk.verify import verify_best

SMALL = CaseConfig(
    name="small",
    n_ctrl=8,
    n_via=16,
    n_starts=4,
    seed=3,
    # a budget of 150 linearisations: the first penalty of 10 makes the starts feasible within
    # it; the default 0.1 lets the cost lead for longer and needs more (config.Solver)
    solver=Solver(max_evals=150, cost_samples=201, penalty_init=10.0),
)


@pytest.fixture(scope="module")
def small_problem():
    return search.prepare(SMALL)


@pytest.fixture(scope="module")
def small_run(tmp_path_factory, small_problem):
    out = tmp_path_factory.mktemp("sweep")
    run = search.run_case(SMALL, out, log=lambda s: None, progress=False, problem=small_problem)
    return out / "small", run


def test_small_search_reaches_feasible_points_and_certifies_by_the_rule(small_run, biped):
    """What holds on any CPU: the search makes the starts feasible (in float64, with margin: the
    rule is 1e-3 in every unit, the search gets to ~1e-5), and a start is marked converged
    exactly when the certificate recomputed from its saved point and multipliers passes."""
    from jaxwalk.certify import certify

    folder, run = small_run
    sol = io.read_npz(folder / "solutions.npz")
    assert np.sum(sol["max_violation"] <= 1e-3) >= 3  # of 4
    prob = search.P.make_problem(biped, SMALL)
    x = prob.x_of(jnp.asarray(sol["ctrl"]))
    c = SMALL.solver
    cert = certify(
        prob, x, sol["lam_eq"], sol["lam_in"], tol=c.tol, stat_tol=c.stat_tol, comp_tol=c.comp_tol
    )
    np.testing.assert_array_equal(sol["converged"], cert.certified & ~sol["failed"])
    conv = sol["converged"]
    assert np.all(np.isfinite(sol["cost"][conv]))
    if conv.any():
        assert run["summary"]["best_cost"] == pytest.approx(
            np.nanmin(np.where(conv, sol["cost"], np.nan))
        )
    s = run["summary"]
    counts = ("n_stopped_on_test", "n_stopped_on_budget", "n_stalled", "n_failed")
    assert sum(s[k] for k in counts) == SMALL.n_starts
    assert {k: s[k] for k in counts} == records.stop_counts(sol, run["config"]["solver"])
    # every group holds at the via points for the reported start
    for g, m in run["summary"]["constraint_margins"].items():
        assert m["max_violation"] <= 1e-3, g


def test_best_solution_passes_the_mujoco_c_recheck(small_run, biped):
    folder, run = small_run
    best = io.read_npz(folder / "best.npz")
    check = verify_best(biped, best)
    assert check["consistency_rule_max_rel"] < 1e-9
    assert check["stance_site_max_offset_m"] < 1e-9
    assert check["cost_rel_diff"] < 0.01
    # the torques recomputed from mj_inverse alone respect the torque limits
    lim = biped.torque_limit
    assert np.all(check["tau_c"] <= lim[:, 1] + 1e-3) and np.all(check["tau_c"] >= lim[:, 0] - 1e-3)
    assert best["t"].shape == (201,) and best["qpos"].shape == (201, 19)
    if run["summary"]["best_cost"] is not None:
        assert float(best["cost"]) == pytest.approx(run["summary"]["best_cost"], rel=1e-6)


def test_files_follow_the_contract_and_a_rerun_skips(small_run, capsys):
    folder, run = small_run
    assert records.case_complete(folder)
    sol = io.read_npz(folder / "solutions.npz")
    assert sol["ctrl"].shape == (4, 12, 8) and sol["ctrl"].dtype == np.float64
    assert sol["init_ctrl"].shape == (4, 12, 8)
    saved = json.loads((folder / "run.json").read_text())
    for key in (
        "robot",
        "stride",
        "width",
        "step_time",
        "n_ctrl",
        "n_via",
        "n_starts",
        "seed",
        "init",
    ):
        assert key in saved["config"]
    assert saved["robot"]["leg_joints"][0] == "left_hip_yaw"
    for f in ("histogram.png", "knee_speed.png", "swing_foot.png", "com_zmp.png", "summary.md"):
        assert (folder / f).stat().st_size > 1000
    before = (folder / "run.json").stat().st_mtime_ns
    assert search.run_sweep([SMALL], folder.parent) == 0
    assert "skipped" in capsys.readouterr().out
    assert (folder / "run.json").stat().st_mtime_ns == before


def test_a_diverging_start_does_not_disturb_the_others(small_problem, small_run):
    """SMALL's starts again in the search's own pool of 4 lanes (its programs), start 1 made
    NaN: it fails on its first evaluation, and the others end bit for bit where the search
    ended them."""
    prob = small_problem
    key = search.jax.random.PRNGKey(SMALL.seed)
    ctrl, _ = search.initial_guesses(prob, key, SMALL.n_starts, SMALL.init, "float64")
    x0 = prob.x_of(ctrl).at[1].set(jnp.nan)
    settings = search.settings_of(SMALL)
    res, _, _ = search.solve_pool(prob, x0, settings, pool=4, log=lambda s: None, progress=False)
    assert bool(res.failed[1]) and int(res.n_evals[1]) == 1
    sol = io.read_npz(small_run[0] / "solutions.npz")
    assert not sol["failed"].any()
    for i in (0, 2, 3):
        assert np.asarray(prob.ctrl(res.x[i])).tobytes() == sol["ctrl"][i].tobytes(), i


def test_a_pool_of_lanes_solves_every_start(small_problem, small_run):
    """More starts than lanes (the search's own 4-lane program): a lane whose start is done takes
    the next start from its beginning. Start 5 is NaN: it fails on its first evaluation, in a
    lane that had finished another start, and disturbs nobody."""
    prob = small_problem
    ctrl, _ = search.initial_guesses(prob, search.jax.random.PRNGKey(3), 4, "arc", "float64")
    x0 = prob.x_of(ctrl)
    x0 = jnp.concatenate([x0, x0[:1], jnp.full_like(x0[:1], jnp.nan)])  # 6 starts, 4 lanes
    settings = search.settings_of(SMALL)
    res, _, _ = search.solve_pool(prob, x0, settings, pool=4, log=lambda s: None, progress=False)
    n_evals, failed = np.asarray(res.n_evals), np.asarray(res.failed)
    assert n_evals.shape == (6,) and bool(failed[5]) and int(n_evals[5]) == 1
    assert np.all(n_evals[:5] > 1) and not failed[:5].any()
    assert np.all(n_evals <= settings.max_evals)


def test_a_warm_start_at_certified_points_keeps_them(small_problem, small_run):
    """Started at the search's own certified points with their saved multipliers (and a large
    first penalty), every lane certifies again next to where it stands, within a few dozen
    linearisations: a point that is a minimum to the solver stays one when it is started
    there. (Measured: 5-35 linearisations, moves of 2e-5 to 1.7e-2 along the flat directions
    of points certified at stationarity 6e-5 to 9e-5 of 1e-4; a cold start from the same
    points moved up to 8e-2.)"""
    folder, _ = small_run
    sol = io.read_npz(folder / "solutions.npz")
    conv = np.asarray(sol["converged"], bool)
    assert conv.any()
    prob = small_problem
    x = jnp.asarray(prob.x_of(jnp.asarray(sol["ctrl"])), jnp.float64)
    settings = search.settings_of(SMALL)
    lanes = search.lanes_of([prob], np.zeros(len(x), int))
    mult = (
        jnp.asarray(sol["lam_eq"], jnp.float64),
        jnp.asarray(sol["lam_in"], jnp.float64),
        jnp.full((len(x),), 1e3, jnp.float64),
    )
    state = search.start_all(lanes, x, settings, mult)
    until = jnp.full((len(x),), settings.max_evals, jnp.int32)
    res = search.S.result(search.resume_all(lanes, state, until, settings))
    moved = np.max(np.abs(np.asarray(res.x) - np.asarray(x)), axis=1)
    for i in np.flatnonzero(conv):
        assert bool(res.converged[i]), (i, res.stationarity[i], res.n_evals[i])
        assert int(res.n_evals[i]) <= 60 and moved[i] < 5e-2, (i, res.n_evals[i], moved[i])


class ThreadHosts:
    """One of two processes of a run played by a thread of this one: `runtime.Hosts`' two
    exchanges, through a barrier (the real ones are collectives of jax.distributed)."""

    def __init__(self, index, slots, barrier):
        self.count, self.index, self.main = 2, index, index == 0
        self.slots, self.barrier = slots, barrier

    def _swap(self, tree, read):
        self.slots[self.index] = jax.tree.map(np.asarray, tree)
        self.barrier.wait()
        out = read(self.slots)
        self.barrier.wait()  # nobody writes the next exchange before both have read this one
        return out

    def gather(self, tree):
        return self._swap(tree, lambda slots: jax.tree.map(lambda *a: np.stack(a), *slots))

    def share(self, tree):
        return self._swap(tree, lambda slots: slots[0])


def test_two_processes_keep_one_book_of_the_lanes(small_problem, small_run):
    """`run_pool` as two processes of SMALL's 4 lanes each (two threads, `ThreadHosts`): SMALL's
    4 starts twice over, 8 lanes in all, the first four on process 0, their repeats on process
    1. Both processes end with every start's result, and each start ends bit for bit as it did
    in one process (small_run), on either process."""
    folder, _ = small_run
    sol = io.read_npz(folder / "solutions.npz")
    prob, settings = small_problem, search.settings_of(SMALL)
    _, _, x0 = search.starts_of(prob, 4, SMALL.seed, SMALL.init, "float64", log=lambda s: None)
    x0 = np.concatenate([x0, x0])
    slots, barrier = [None, None], threading.Barrier(2, timeout=600)
    jobs = [search._Given(prob, x0) for _ in range(2)]
    stats = [None, None]

    def process(i):
        hosts = ThreadHosts(i, slots, barrier)
        stats[i] = search.run_pool(
            [jobs[i]], settings, pool=4, log=lambda s: None, progress=False, hosts=hosts
        )

    threads = [threading.Thread(target=process, args=(i,)) for i in range(2)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert [s["lanes"] for s in stats] == [8, 8] and stats[0]["processes"] == 2
    results = [job.result[0] for job in jobs]
    for field in ("x", "n_evals", "converged", "lam_in"):
        a, b = (np.asarray(getattr(r, field)) for r in results)
        assert a.tobytes() == b.tobytes(), field  # the same book on both processes
        assert a[:4].tobytes() == a[4:].tobytes(), field  # process 0's starts = process 1's
    used = int(np.sum(results[0].n_evals))  # every linearisation of every start, counted once
    assert [s["evaluations_used"] for s in stats] == [used, used]
    computed = [s["evaluations_computed"] for s in stats]
    if search.lanes_in_lockstep():  # one vmap per device: lanes wait for the slowest
        assert computed[0] == computed[1] >= used
    else:  # on CPU each lane runs alone: a lane that is done computes nothing
        assert computed == [used, used]
    ctrl = np.asarray(prob.ctrl(jnp.asarray(results[0].x[:4], jnp.float64)))
    assert ctrl.tobytes() == sol["ctrl"].tobytes()  # = one process's


class Interrupted(Exception):
    pass


class KeptJob(search._Given):
    """A pool job that keeps its finished starts as `CaseJob` does, in memory: it stops the
    run at its first keep (`stop`), or resumes from what another kept (`saved`)."""

    def __init__(self, problem, x0, saved=None, stop=False):
        super().__init__(problem, x0)
        self.kept, self._saved, self.stop = [], saved, stop

    def saved(self, x0):
        assert np.asarray(x0).tobytes() == np.asarray(self.x0).tobytes()
        return self._saved

    def keep(self, done, results, solve_s):
        self.kept.append((done, {k: v.copy() for k, v in results.items()}, solve_s))
        if self.stop:
            raise Interrupted


def test_an_interrupted_pool_resumes_where_it_stopped(small_problem, small_run, monkeypatch):
    """SMALL's 4 starts twice over in 4 lanes, interrupted where the first starts are done and
    kept (4 are not even begun then); the rerun from what was kept solves only the others
    (its linearisations are theirs alone) and ends with every start as one uninterrupted run
    does (small_run), bit for bit, the restored ones included."""
    folder, _ = small_run
    sol = io.read_npz(folder / "solutions.npz")
    prob, settings = small_problem, search.settings_of(SMALL)
    _, _, x0 = search.starts_of(prob, 4, SMALL.seed, SMALL.init, "float64", log=lambda s: None)
    x0 = np.concatenate([x0, x0])
    monkeypatch.setattr(search, "KEEP_EVERY_S", 0.0)
    quiet = dict(pool=4, log=lambda s: None, progress=False)
    first = KeptJob(prob, x0, stop=True)
    with pytest.raises(Interrupted):
        search.run_pool([first], settings, **quiet)
    done, results, solve_s = first.kept[-1]
    assert 0 < done.sum() <= 4 and not done[4:].any() and solve_s > 0
    again = KeptJob(prob, x0, saved=(done, results, solve_s))
    stats = search.run_pool([again], settings, **quiet)
    res, _, resumed_s = again.result
    n_evals = np.asarray(res.n_evals)
    assert stats["evaluations_used"] == int(n_evals[~done].sum())  # the kept ones not redone
    assert resumed_s > solve_s  # the interrupted run's time is counted in
    for field in ("x", "n_evals", "converged", "lam_in"):
        a = np.asarray(getattr(res, field))
        assert a[:4].tobytes() == a[4:].tobytes(), field
        assert a[done].tobytes() == results[field][done].tobytes(), field
    ctrl = np.asarray(prob.ctrl(jnp.asarray(res.x[:4], jnp.float64)))
    assert ctrl.tobytes() == sol["ctrl"].tobytes()


def test_a_case_keeps_its_finished_starts_in_its_progress_file(small_problem, tmp_path):
    """CaseJob's progress file: written atomically, read back with each field's dtype, and
    refused (every start solved again, said in one line) when it was made from other starts or
    cannot be read."""
    lines = []
    job = search.CaseJob(SMALL, tmp_path, small_problem, log=lines.append)
    job.x0 = np.arange(12.0).reshape(4, 3)
    done = np.array([True, False, True, False])
    results = {k: np.zeros((4, 2), np.float32) for k in search.S.Result._fields}
    results["x"] = np.linspace(0, 1, 8, dtype=np.float32).reshape(4, 2)
    results["converged"] = np.array([True, False, False, False])
    job.keep(done, results, 12.5)
    assert [p.name for p in (tmp_path / "small").iterdir()] == [search.PROGRESS]
    got_done, got, solve_s = job.saved(job.x0)
    assert got_done.tolist() == done.tolist() and solve_s == job.resumed_s == 12.5
    assert got.keys() == results.keys()
    for k, v in results.items():
        assert got[k].dtype == v.dtype and got[k].tobytes() == v.tobytes(), k
    assert lines[-1] == "  resumed: 2 of 4 starts finished by an earlier run"
    assert job.saved(job.x0 + 1e-12) is None
    assert lines[-1].endswith("made from other starts; every start is solved again")
    job.progress_path.write_bytes(b"not a zip")
    assert job.saved(job.x0) is None
    assert "cannot be read" in lines[-1] and str(job.progress_path) in lines[-1]


def test_every_gait_of_a_layout_runs_the_programs_compiled_for_another(small_problem, small_run):
    """The gait's numbers are arguments of the compiled search, not constants: another stride,
    width, step time, floor clearance and speed limit, with SMALL's sizes, compile nothing (the
    guesses, the solve, the assessment and the certificate) and give that gait's own numbers:
    its exact cost and violations recomputed by programs compiled for it alone (its numbers
    baked in as constants), and a certificate computed op by op, agree to rounding."""
    from jaxwalk import certify

    other = dataclasses.replace(
        SMALL,
        name="other",
        stride=0.2,
        width=0.21,
        step_time=0.7,
        constraints=dataclasses.replace(SMALL.constraints, floor_clearance=0.04, speed_scale=0.9),
    )
    prob = search.prepare(other)
    assert prob.layout == small_problem.layout and prob.robot is small_problem.robot
    # the one-point certificate and Jacobian (least-squares multipliers, for the points the
    # solver's multipliers leave uncertified) in SMALL's layout, whatever SMALL's points needed
    sol = io.read_npz(small_run[0] / "solutions.npz")
    x0 = small_problem.x_of(jnp.asarray(sol["ctrl"][0]))
    certify.certify(small_problem, x0, sol["lam_eq"][0], sol["lam_in"][0])
    certify.jacobian(small_problem)(x0)
    before = dict(programs.counts), set(programs._calls)
    r = search.global_search(
        prob, n_starts=4, seed=3, strategy="arc", log=lambda s: None, progress=False
    )
    # the guesses, the solve, the refill, the assessment and the certificate: SMALL's stored
    # programs, called again (no new key, nothing traced or loaded)
    assert (programs.counts, set(programs._calls)) == before
    assert r.compile_s < 5.0  # the solve's program was there: only its dispatch

    # the same points judged by programs that bake this gait's numbers in
    ctrl = jnp.asarray(r.ctrl)
    cost = search.jax.jit(lambda c: search.P.exact_cost(prob, c))(ctrl)
    np.testing.assert_allclose(np.asarray(cost), r.cost, rtol=1e-9)
    viol = search.jax.jit(lambda c: search.P.violations(prob, c))(ctrl)
    for g, v in viol.items():
        np.testing.assert_allclose(np.asarray(v), r.violation[g], rtol=1e-9, atol=1e-12)
    # the certificate of one point evaluated op by op, with this gait's numbers as they are
    # (a jit of the dense Jacobian with them baked in would compile for as long as the search)
    x = np.asarray(prob.x_of(ctrl))[0]
    lam = np.asarray(r.solver.lam_eq[0], np.float64), np.asarray(r.solver.lam_in[0], np.float64)
    with search.jax.disable_jit():
        eager = certify.kkt(prob, jnp.asarray(x), *map(jnp.asarray, lam))
    traced = certify.certify(prob, x, *lam)
    np.testing.assert_allclose(traced.stationarity, float(eager.stationarity), rtol=1e-7)
    np.testing.assert_allclose(traced.max_violation, float(eager.max_violation), atol=1e-12)
    # and they are this gait's: the swing sole ends on its own footprint
    assert np.all(r.violation["swing_position"][r.converged] <= 1e-3)


def test_two_cases_share_one_pool_and_each_gets_its_own_files(small_problem, small_run, tmp_path):
    """Two gaits in one pool of SMALL's 4 lanes (its program: nothing compiles): the second
    case's starts take the lanes the first one's finished starts leave, each case's folder is
    complete as soon as its own starts are, and the second gives what it gives alone: the same
    starts, certified the same, the same costs bit for bit (a start's arithmetic does not depend
    on its lane)."""
    other = dataclasses.replace(SMALL, name="other", stride=0.2, width=0.21, step_time=0.7)
    prob = search.prepare(other)
    jobs = [search.CaseJob(SMALL, tmp_path, small_problem, log=lambda s: None)]
    jobs.append(search.CaseJob(other, tmp_path, prob, log=lambda s: None))
    before, lines = set(programs._calls), []
    search.run_pool(jobs, search.settings_of(SMALL), pool=4, log=lines.append, progress=False)
    assert set(programs._calls) == before
    # the line `jaxwalk bench compile` reads: the solve's compile and the stored programs
    (solve,) = [m for m in map(bench._SOLVE_LINE.search, lines) if m]
    assert float(solve.group(1)) < 5.0 and int(solve.group(2)) + int(solve.group(3)) >= 3
    for name in ("small", "other"):
        assert records.case_complete(tmp_path / name)
    pooled = io.read_npz(tmp_path / "other" / "solutions.npz")
    alone = search.global_search(
        prob, n_starts=4, seed=3, strategy="arc", log=lambda s: None, progress=False
    )
    np.testing.assert_array_equal(pooled["init_ctrl"], alone.init_ctrl)
    np.testing.assert_array_equal(pooled["converged"], alone.converged)
    np.testing.assert_array_equal(pooled["cost"], alone.cost)
    np.testing.assert_array_equal(pooled["ctrl"], alone.ctrl)


def test_a_sweep_lets_go_of_a_layouts_programs_once_no_later_pool_needs_them(tmp_path, monkeypatch):
    """One pool per program, in the sweep's order; after each, the programs are released
    (`search.release_programs`) unless a later pool runs the same robot and layout: here the
    two n_ctrl = 8 pools keep theirs across the n_ctrl = 6 pool between them (nothing is solved:
    `run_pool` only records)."""
    events = []
    monkeypatch.setattr(
        search, "run_pool", lambda jobs, *a, **k: events.append([j.case.name for j in jobs])
    )
    monkeypatch.setattr(search, "release_programs", lambda: events.append("release"))
    cases = [
        SMALL,
        dataclasses.replace(SMALL, name="wider", width=0.21),  # same layout and settings
        dataclasses.replace(SMALL, name="np6", n_ctrl=6),  # another layout
        dataclasses.replace(  # the first layout again, with other settings: another pool
            SMALL, name="pen1", solver=dataclasses.replace(SMALL.solver, penalty_init=1.0)
        ),
    ]
    assert search.run_sweep(cases, tmp_path) == 0
    assert events == [["small", "wider"], ["np6"], "release", ["pen1"], "release"]


def test_release_programs_drops_the_loaded_programs(monkeypatch):
    """What `release_programs` lets go of: this process's loaded programs (`programs.forget`:
    a later call loads them from the disk again)."""
    called = []
    monkeypatch.setattr(programs, "forget", lambda: called.append("forget"))
    search.release_programs()
    assert called == ["forget"]


@pytest.mark.parametrize("strategy", ["line", "arc"])
def test_start_i_is_the_same_in_any_batch(biped, strategy):
    """Start i's guess comes from the seed and i alone, bit for bit, in the search's own float32:
    the first K starts of a large search are the starts of a K-start search (the program runs
    start by start, so no batch shape rounds them)."""
    prob = search.P.make_problem(biped, SMALL)
    key = search.jax.random.PRNGKey(7)
    small, n_small = search.initial_guesses(prob, key, 3, strategy, "float32")
    large, n_large = search.initial_guesses(prob, key, 9, strategy, "float32")
    assert small.dtype == large.dtype == np.float32
    np.testing.assert_array_equal(np.asarray(large[:3]), np.asarray(small))
    assert 0 <= int(n_small) <= 3 and int(n_small) <= int(n_large) <= 9


def test_unreachable_stride_rejected_before_compiling():
    with pytest.raises(ConfigError, match="stride"):
        search.prepare(dataclasses.replace(SMALL, stride=2.5))


def test_recheck_of_the_saved_case_passes_at_the_via_points(small_run):
    from jaxwalk.verify import recheck_case

    folder, _ = small_run
    r = recheck_case(folder)
    assert r["passed"], r
    assert r["via_points"] == SMALL.n_via
    assert max(r["violations_at_via_points"].values()) <= SMALL.solver.tol
    assert set(r["violations_at_via_points"]) >= {
        "joint_torque",
        "friction",
        "zmp",
        "floor",
        "swing_position",
        "swing_velocity",
    }


def test_a_fixed_step_with_the_default_states_is_prepared():
    """periodic = false alone: a step from rest to rest, the angles at both ends free, the swing
    sole from -stride to +stride (tests/test_fixed_step.py has the rest)."""
    prob = search.prepare(dataclasses.replace(SMALL, periodic=False))
    assert prob.free_q == (True, True)
    assert prob.n_free == 12 * (SMALL.n_ctrl - 6 + 2)
    assert list(prob.start[:2]) == [-SMALL.stride, -SMALL.width]


def test_warm_start_source_picks_the_nearest_converged_gait(tmp_path):
    import dataclasses

    from jaxwalk import io
    from jaxwalk.config import CaseConfig
    from jaxwalk.search import warm_start_source

    me = CaseConfig(name="me", stride=0.25, step_time=0.8, warm_starts=2)

    def write(name, n_conv, **gait):
        c = dataclasses.replace(me, name=name, warm_starts=0, **gait)
        d = tmp_path / name
        d.mkdir()
        cost = np.array([3.0, 1.0, 2.0, np.nan])
        ctrl = np.arange(4)[:, None, None] * np.ones((4, 12, c.n_ctrl))
        conv = np.array([True, True, n_conv > 2, False])
        io.write_npz(d / "solutions.npz", ctrl=ctrl, cost=cost, converged=conv)
        io.write_npz(d / "best.npz", ctrl=ctrl[1])
        records.write_run(d, run_record(c.to_dict(), {"n_converged": n_conv}))

    write("near_failed", 0, stride=0.26)  # nearest, but nothing converged
    write("near", 3, stride=0.20)
    write("far", 3, stride=0.40)
    write("other_np", 3, stride=0.25, n_ctrl=10)  # a different problem: never a source
    name, ctrl = warm_start_source(me, tmp_path)
    assert name == "near"
    np.testing.assert_array_equal(ctrl[:, 0, 0], [1.0, 2.0])  # cheapest converged first
    assert warm_start_source(dataclasses.replace(me, warm_starts=0), tmp_path) == (None, None)


def test_the_first_penalty_is_the_case_setting():
    """Recorded in run.json's config.solver; a run.json without it (earlier runs) reads back as
    the 10 they were run with."""
    assert search.settings_of(CaseConfig(name="x")).penalty_init == 0.1
    mine = dataclasses.replace(SMALL, solver=dataclasses.replace(SMALL.solver, penalty_init=1.0))
    assert search.settings_of(mine).penalty_init == 1.0
    d = mine.to_dict()
    assert d["solver"]["penalty_init"] == 1.0
    assert CaseConfig.from_dict(d).solver.penalty_init == 1.0
    del d["solver"]["penalty_init"]
    assert CaseConfig.from_dict(d).solver.penalty_init == 10.0
    assert CaseConfig.from_dict({"name": "x"}).solver.penalty_init == 0.1  # no record: default


def test_solve_tol_sets_the_solvers_feasibility_test_and_defaults_to_1e_6():
    """1e-6 by default asks the solver for 1000 times less than the certificate's tol, or tol
    where that is tighter; None (and a run.json without it) is tol, the scaled FEAS_TOL itself;
    a looser one than tol is refused."""
    from jaxwalk import problem as P
    from jaxwalk.config import ConfigError

    assert search.settings_of(CaseConfig(name="x")).feas_tol == pytest.approx(P.FEAS_TOL * 1e-3)
    legacy = dataclasses.replace(SMALL, solver=dataclasses.replace(SMALL.solver, solve_tol=None))
    assert search.settings_of(legacy).feas_tol == P.FEAS_TOL
    # a certificate tighter than 1e-6, set in Python (a sweep file sets solve_tol = tol itself)
    tight = CaseConfig(name="x", solver=Solver(tol=1e-7))
    assert tight.solver.solve_tol == 1e-6 and search.settings_of(tight).feas_tol == P.FEAS_TOL
    d = CaseConfig(name="x").to_dict()
    assert CaseConfig.from_dict(d).solver.solve_tol == 1e-6
    del d["solver"]["solve_tol"]
    assert CaseConfig.from_dict(d).solver.solve_tol is None
    d["solver"]["solve_tol"] = 1e-2
    with pytest.raises(ConfigError, match="key 'solver.solve_tol' = 0.01 is looser than"):
        CaseConfig.from_dict(d)


def test_model_tol_is_the_case_setting_and_off_in_earlier_runs():
    """1e-3 by default; a run.json without it is an earlier run's, which took every Newton
    iteration (0)."""
    assert search.settings_of(CaseConfig(name="x")).model_tol == 1e-3
    mine = dataclasses.replace(SMALL, solver=dataclasses.replace(SMALL.solver, model_tol=1e-4))
    assert search.settings_of(mine).model_tol == 1e-4
    d = mine.to_dict()
    assert CaseConfig.from_dict(d).solver.model_tol == 1e-4
    del d["solver"]["model_tol"]
    assert CaseConfig.from_dict(d).solver.model_tol == 0.0
    assert CaseConfig.from_dict({"name": "x"}).solver.model_tol == 1e-3  # no record: default


def test_violation_decrease_is_the_case_setting_and_0_9_in_earlier_runs():
    """The penalty's growth test; a run.json without it is an earlier run's, which ran 0.9."""
    default = CaseConfig(name="x").solver.violation_decrease
    assert search.settings_of(CaseConfig(name="x")).violation_decrease == default
    solver = dataclasses.replace(SMALL.solver, violation_decrease=0.3)
    mine = dataclasses.replace(SMALL, solver=solver)
    assert search.settings_of(mine).violation_decrease == 0.3
    d = mine.to_dict()
    assert CaseConfig.from_dict(d).solver.violation_decrease == 0.3
    del d["solver"]["violation_decrease"]
    assert CaseConfig.from_dict(d).solver.violation_decrease == 0.9


def test_sqp_rounds_is_the_case_setting_and_off_in_earlier_runs():
    """The opt-in SQP steps reach the solver from the case; a run.json without the key ran the
    augmented Lagrangian (0), as the default does."""
    assert search.settings_of(CaseConfig(name="x")).sqp_rounds == 0
    mine = dataclasses.replace(SMALL, solver=dataclasses.replace(SMALL.solver, sqp_rounds=2))
    assert search.settings_of(mine).sqp_rounds == 2
    d = mine.to_dict()
    assert CaseConfig.from_dict(d).solver.sqp_rounds == 2
    del d["solver"]["sqp_rounds"]
    assert CaseConfig.from_dict(d).solver.sqp_rounds == 0
