"""The `jaxwalk` command: energy-optimal walking steps for biped robots (sweep, report, verify,
simulate, baseline, bench, walk, export, startstop, check).

Process-wide JAX settings (XLA flags, the persistent compilation cache) are `runtime.setup_jax`'s.
Bad input (a file, a key, an option) is an `io.InputError`: one line naming it, status 2.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
from pathlib import Path

from jaxwalk.io import InputError, out_folder
from jaxwalk.runtime import setup_jax


def cmd_check(args) -> int:
    """Print the robot and check the dynamics against MuJoCo C on random states."""
    setup_jax(x64=True)
    import numpy as np

    from jaxwalk.dynamics import stance_dynamics_jit
    from jaxwalk.robot import load_robot
    from jaxwalk.verify import verify_best

    robot = load_robot(args.robot)
    print(robot.describe())
    rng = np.random.default_rng(0)
    lo, hi = robot.angle_limit.T
    q = rng.uniform(lo + 0.05, hi - 0.05, (8, 12))
    qd, qdd = rng.uniform(-2, 2, (8, 12)), rng.uniform(-20, 20, (8, 12))
    worst = 0.0
    for stance in ("left", "right"):
        out = stance_dynamics_jit(robot, q, qd, qdd, stance)
        states = {k: np.asarray(getattr(out, k)) for k in ("qpos", "qvel", "qacc", "tau", "wrench")}
        check = verify_best(robot, {**states, "t": np.arange(len(q)), "cost": 0.0}, stance=stance)
        worst = max(worst, check["consistency_rule_max_rel"])
    print(
        f"dynamics check against mj_inverse (16 random states, both stances): "
        f"max relative error {worst:.2e}"
    )
    from jaxwalk.simulate import sim_spec

    _, notes = sim_spec(robot)  # refuses (RobotError, named) what cannot be simulated
    print("simulation model (jaxwalk simulate, from the MJCF as shipped):")
    for line in notes:
        print(f"  {line}")
    return 0 if worst < 1e-8 else 1


BENCH_SOLVERS = (
    "jaxwalk", "ipopt", "slsqp", "ipopt-from-jaxwalk", "jaxwalk-from-slsqp", "jaxwalk-from-ipopt"
)  # fmt: skip


def _positive(args, *names) -> None:
    for name in names:
        value = getattr(args, name)
        if value is not None and value < 1:
            raise InputError(f"--{name.replace('_', '-')} must be >= 1, got {value}")


def _floats(args, name: str) -> tuple[float, ...]:
    """A comma-separated list option of gains >= 0."""
    flag = "--" + name.replace("_", "-")
    try:
        values = tuple(float(v) for v in getattr(args, name).split(","))
    except ValueError:
        text = getattr(args, name)
        raise InputError(f"{flag}: not a comma-separated list of numbers: {text!r}") from None
    if not all(v >= 0 for v in values):
        raise InputError(f"{flag}: gains must be >= 0, got {getattr(args, name)}")
    return values


def _ipopt_options(items) -> dict:
    """--ipopt-option NAME=VALUE, repeated: IPOPT options by name, each value an int, a float
    or a word, as IPOPT's own options file reads them."""
    options = {}
    for item in items or ():
        name, sep, text = item.partition("=")
        if not sep or not name.strip() or not text.strip():
            raise InputError(f"--ipopt-option: expected NAME=VALUE, got {item!r}")
        for kind in (int, float, str):
            try:
                options[name.strip()] = kind(text.strip())
                break
            except ValueError:
                continue
    return options


def _start_index(text: str | None) -> list[int] | None:
    """--start-index: comma-separated start indices and ranges a-b (inclusive)."""
    if text is None:
        return None
    index = []
    try:
        for part in text.split(","):
            lo, sep, hi = part.strip().partition("-")
            index += list(range(int(lo), int(hi) + 1)) if sep else [int(lo)]
    except ValueError:
        raise InputError(
            f"--start-index: expected indices and ranges like 0-23,126, got {text!r}"
        ) from None
    if not index or min(index) < 0:
        raise InputError(f"--start-index: expected indices >= 0, got {text!r}")
    return sorted(set(index))


def _on_off(text: str) -> tuple[bool, ...]:
    """--footstep-correction: a comma-separated list of on / off."""
    words = text.split(",")
    if any(w not in ("on", "off") for w in words):
        raise InputError(f"--footstep-correction: expected on, off or on,off, got {text!r}")
    return tuple(w == "on" for w in words)


def _counts(text: str) -> tuple[int, ...]:
    try:
        counts = tuple(int(v) for v in text.split(","))
    except ValueError:
        counts = ()
    if not counts or min(counts) < 1:
        raise InputError(f"--devices: expected device counts >= 1, comma-separated, got {text!r}")
    return counts


BENCH_WHAT = (
    "dynamics", "search", "peers", "stabiliser", "trip", "compile", "devices", "newton", "tighten"
)  # fmt: skip


def _model_tols(text: str | None, what: str) -> tuple[float, ...] | None:
    """--model-tol: one value >= 0 for search, comma-separated values for newton."""
    if text is None:
        return (0.0, 1e-3) if what == "newton" else None
    try:
        tols = tuple(float(v) for v in text.split(","))
    except ValueError:
        tols = ()
    if not tols or min(tols) < 0 or not all(math.isfinite(t) for t in tols):
        raise InputError(f"--model-tol: expected values >= 0, comma-separated, got {text!r}")
    if what != "newton" and len(tols) > 1:
        raise InputError(f"--model-tol: {what} takes one value, got {text!r}")
    return tols


def cmd_bench(args) -> int:
    _positive(args, "starts", "via", "repeats", "jobs")
    counts = _counts(args.devices) if args.devices is not None else None
    tols = _model_tols(args.model_tol, args.what)
    if args.config is None:
        args.config = "sweeps/compile_bench.toml" if args.what == "compile" else "sweeps/paper.toml"
    try:
        pools = tuple(int(v) for v in args.pool.split(","))
    except ValueError:
        raise InputError(
            f"--pool: expected lanes or a comma-separated list, got {args.pool!r}"
        ) from None
    if min(pools) < 1:
        raise InputError(f"--pool must be >= 1, got {min(pools)}")
    if args.max_time <= 0:
        raise InputError(f"--max-time must be > 0 s, got {args.max_time}")
    solvers = tuple(args.solvers.split(","))
    unknown = [n for n in solvers if n not in BENCH_SOLVERS]
    if unknown:
        raise InputError(
            f"--solvers: unknown solver {unknown[0]!r} (choose from {', '.join(BENCH_SOLVERS)})"
        )
    _ipopt_options(args.ipopt_option)
    start_index = _start_index(args.start_index)
    if start_index is not None and args.what not in ("peers", "tighten"):
        raise InputError("--start-index is for peers and tighten (the others take --starts)")
    if args.what == "tighten" and (args.against is None or start_index is None):
        raise InputError("tighten needs --against SOLUTIONS_NPZ and --start-index")
    if not args.tol > 0:
        raise InputError(f"--tol must be > 0, got {args.tol}")
    if start_index is not None and args.starts is not None:
        raise InputError("--start-index and --starts: give one of them")
    peer_starts = start_index or args.starts or 8
    if args.what == "stabiliser":
        if args.case is None:
            raise InputError("stabiliser needs --case CASE_DIR (a case folder with best.npz)")
        from jaxwalk.simulate import load_plan

        load_plan(args.case)  # names the missing folder or file
        optional = ("servo_kp", "servo_kd", "zmp_blend")
        for name in ("k_p", "k_c") + tuple(n for n in optional if getattr(args, n)):
            _floats(args, name)
        _on_off(args.footstep_correction)
        if args.steps < 1:
            raise InputError(f"--steps must be >= 1, got {args.steps}")
        if args.trials < 0:
            raise InputError(f"--trials must be >= 0, got {args.trials}")
    elif args.what != "dynamics":
        from jaxwalk.config import load_sweep

        load_sweep(args.config, starts=args.starts)  # a bad sweep file fails before any compile
    if args.against is not None:
        from jaxwalk import io

        io.read_npz(args.against, ("cost", "converged"))
    if args.what == "peers":
        from jaxwalk.bench import check_polish_inputs

        check_polish_inputs(Path(args.out) / "peers", peer_starts, solvers)
    out = out_folder(args.out)
    # searches and certificates are float64
    setup_jax(x64=args.what in ("search", "peers", "trip", "tighten"))
    if args.what == "dynamics":
        from jaxwalk.bench import bench_dynamics

        bench_dynamics(
            starts=args.starts or 500,
            via=args.via,
            repeats=args.repeats or 5,
            out=out / "dynamics.json",
        )
        return 0
    if args.what == "stabiliser":
        from jaxwalk.bench import bench_stabiliser

        bench_stabiliser(
            args.case,
            out,
            k_p=_floats(args, "k_p"),
            k_c=_floats(args, "k_c"),
            servo_kp=_floats(args, "servo_kp") if args.servo_kp else None,
            servo_kd=_floats(args, "servo_kd") if args.servo_kd else None,
            footstep_correction=_on_off(args.footstep_correction),
            zmp_blend=_floats(args, "zmp_blend") if args.zmp_blend else None,
            trials=args.trials,
            steps=args.steps,
            jobs=args.jobs,
        )
        return 0
    if args.what == "peers":
        from jaxwalk.bench import bench_peers

        bench_peers(
            config=args.config,
            starts=peer_starts,
            out=out / "peers",
            solvers=solvers,
            max_time=args.max_time,
            ipopt_hessian=args.ipopt_hessian,
            jobs=args.jobs,
            ipopt_options=_ipopt_options(args.ipopt_option),
        )
        return 0
    if args.what == "tighten":
        from jaxwalk.bench import bench_tighten

        bench_tighten(args.against, start_index, config=args.config, tol=args.tol, out=out)
        return 0
    if args.what == "compile":
        from jaxwalk.bench import bench_compile

        bench_compile(
            config=args.config,
            runs=args.repeats or 2,
            devices=counts,
            pool=pools[0],
            out=out / "compile.json",
        )
        return 0
    if args.what == "devices":
        from jaxwalk.bench import bench_devices

        bench_devices(
            config=args.config,
            starts=args.starts or 16,
            pool=pools[0],
            counts=counts or (1, 2),
            repeats=args.repeats or 1,
            out=out,
        )
        return 0
    if args.what == "newton":
        from jaxwalk.bench import bench_newton

        bench_newton(
            config=args.config,
            starts=args.starts or 16,
            pool=pools[0],
            tols=tols,
            repeats=args.repeats or 2,
            out=out,
        )
        return 0
    if args.what == "trip":
        from jaxwalk.bench import bench_trip

        bench_trip(
            config=args.config,
            lanes=args.starts or 64,
            repeats=args.repeats or 5,
            out=out / "trip.json",
        )
        return 0
    from jaxwalk.search import bench_pool, bench_search

    if len(pools) > 1:
        bench_pool(config=args.config, starts=args.starts, pools=pools, out=out)
        return 0
    bench_search(
        config=args.config,
        starts=args.starts,
        out=out / "search.json",
        against=args.against,
        pool=pools[0],
        model_tol=tols[0] if tols else None,
    )
    return 0


def cmd_sweep(args) -> int:
    from jaxwalk.config import load_study, load_sweep

    _positive(args, "pool", "num_processes")

    cases = load_sweep(args.config, starts=args.starts, seed=args.seed)
    study = load_study(args.config)
    out_folder(args.out, create=False)  # created once every case is checked
    setup_jax(x64=True)  # the solve runs in the case's dtype; the assessment is float64
    if args.distributed or args.coordinator or args.num_processes or args.process_id is not None:
        explicit = (args.coordinator, args.num_processes, args.process_id)
        if any(a is None for a in explicit) and not all(a is None for a in explicit):
            raise InputError(
                "--coordinator, --num-processes and --process-id go together (or give "
                "--distributed alone, to read them from the cluster's environment)"
            )
        if args.num_processes is not None and not 0 <= args.process_id < args.num_processes:
            raise InputError(f"--process-id: {args.process_id} is not in 0 ... --num-processes - 1")
        from jaxwalk.runtime import start_processes

        start_processes(*explicit)
    from jaxwalk.search import run_sweep

    return run_sweep(
        cases, Path(args.out), config_path=Path(args.config), study=study, pool=args.pool
    )


def cmd_verify(args) -> int:
    """Re-check saved cases with MuJoCo C; writes verification.json into each case folder."""
    setup_jax(x64=True)
    from jaxwalk import io
    from jaxwalk.verify import recheck_case

    cases = _case_dirs("verify", Path(args.dir))
    if cases is None:
        return 2
    failed = bad = 0
    for case_dir in cases:
        try:
            r = recheck_case(case_dir)
        except InputError as e:  # reported; the other cases are still checked
            print(f"jaxwalk verify: {e}", file=sys.stderr)
            bad += 1
            continue
        io.write_json(case_dir / "verification.json", r)
        worst = max(r["violations_at_via_points"].items(), key=lambda kv: kv[1])
        print(
            f"{case_dir}: {'passed' if r['passed'] else 'FAILED'}  rule "
            f"{r['consistency_rule_max_rel']:.1e}  cost {r['cost_from_mj_inverse']:.4f} J "
            f"(saved {r['cost_saved']:.4f}, rel {r['cost_rel_diff']:.1e})  worst at via points "
            f"{worst[0]} {worst[1]:.2e}"
        )
        failed += not r["passed"]
    return 2 if bad else 1 if failed else 0


def cmd_report(args) -> int:
    from jaxwalk.report import report_dir

    for p in report_dir(Path(args.dir)):
        print(p)
    return 0


def _load_case(cmd: str, case_dir: Path):
    """(plan, run, robot) of a case folder, or an error message for the user."""
    from jaxwalk.robot import load_robot
    from jaxwalk.simulate import load_plan

    plan, run = load_plan(case_dir)  # run.json checked against records.RunRecord
    cfg = run["config"]
    if not cfg.get("periodic", True):
        raise InputError(
            f"{case_dir / 'run.json'}: key 'config.periodic' is false: {cmd} repeats a periodic"
            " step, and this case is a fixed-configuration step (one step between given states)"
        )
    if not run["summary"]["n_converged"]:
        print(
            f"jaxwalk {cmd}: {case_dir}: warning: no start converged; best.npz is the least"
            " infeasible start",
            file=sys.stderr,
        )
    return plan, run, load_robot(cfg["robot"])


def _open_case(cmd: str, args, case_dir: Path):
    """(plan, run, robot) of a case folder for jaxwalk simulate / baseline, or None after
    printing the one-line error."""
    try:
        return _load_case(cmd, case_dir)
    except InputError as e:
        print(f"jaxwalk {cmd}: {e}", file=sys.stderr)
        return None


def _check_sim_options(args) -> None:
    _positive(args, "steps")
    if args.trials < 0:
        raise InputError(f"--trials must be >= 0, got {args.trials}")
    if getattr(args, "z_c", None) is not None and not args.z_c > 0:
        raise InputError(f"--z-c must be a COM height > 0 m, got {args.z_c}")
    for field in ("k_p", "k_c", "servo_kp", "servo_kd"):
        if not getattr(args, field) >= 0:
            flag = "--" + field.replace("_", "-")
            raise InputError(f"{flag} must be a gain >= 0, got {getattr(args, field)}")
    if not args.zmp_blend >= 0:
        raise InputError(f"--zmp-blend must be a duration >= 0 s, got {args.zmp_blend}")
    if args.out is not None:
        out_folder(args.out, create=False)  # made once the case is read


def _case_dirs(cmd: str, root: Path) -> list[Path] | None:
    """The case folders a command runs on: ``root`` itself, or every case folder of a sweep
    folder; None (after the one-line error) when there is none."""
    if root.is_file():
        print(
            f"jaxwalk {cmd}: {root}: is a file; give a case folder or a sweep folder",
            file=sys.stderr,
        )
        return None
    if not root.is_dir():
        print(f"jaxwalk {cmd}: {root}: no such case folder", file=sys.stderr)
        return None
    if not (root / "run.json").is_file():
        cases = sorted(p for p in root.iterdir() if (p / "run.json").is_file())
        if not cases:
            print(
                f"jaxwalk {cmd}: {root}: missing run.json (not a case or sweep folder)",
                file=sys.stderr,
            )
            return None
        return cases
    return [root]


def _sim_options(p, what: str) -> None:
    p.add_argument("case_dir", metavar="CASE_DIR", help=what)
    p.add_argument("--steps", type=int, default=10, help="periodic steps to walk")
    p.add_argument(
        "--trials",
        type=int,
        default=10,
        help="perturbed executions besides the nominal one, each with its own draw of the "
        "default model errors (masses and inertias +-10%%, elastic joints, force-sensor noise: "
        "simulate.DEFAULT_ERRORS)",
    )
    p.add_argument("--out", default=None, help="output folder (default: the case folder itself)")
    p.add_argument(
        "--push",
        type=float,
        nargs=2,
        default=None,
        metavar=("FX", "FY"),
        help="also push the pelvis in the perturbed trials with this force, N, at t = 1.0 s "
        "for 0.1 s",
    )
    p.add_argument(
        "--no-balance", action="store_true", help="turn the ZMP balancer (paper eq. 20) off"
    )
    p.add_argument(
        "--no-footstep-correction",
        action="store_true",
        help="place each swing foot at the planned distance from where the stance foot stands, "
        "not on its planned footprint in the world (the landing errors then add up)",
    )
    # The stabiliser's gains (simulate.Gains): its defaults are tuned for biped12; another
    # robot needs its own (results/bench/stabiliser_5ms/stabiliser.md shows how they were chosen).
    from jaxwalk.simulate import Gains

    g = Gains()
    for flag, field, text in (
        ("--k-p", "k_p", "ZMP gain k_p of eq. 20, 1/s"),
        ("--k-c", "k_c", "COM gain k_c of eq. 20, 1/s (stable on a linear pendulum if k_c > k_p)"),
        ("--servo-kp", "servo_kp", "joint position gain of the servos, N m/rad"),
        ("--servo-kd", "servo_kd", "joint velocity gain of the servos, N m s/rad"),
        (
            "--zmp-blend",
            "zmp_blend",
            "s over which the desired ZMP moves from the old stance foot to the new one after a "
            "support change (paper Section V's fast interpolation; 0: an instant switch)",
        ),
    ):
        p.add_argument(flag, dest=field, type=float, default=getattr(g, field), help=text)


def _errors_and_gains(args):
    """The trials' model errors (with ``--push``) and the stabiliser's gains, as the options say."""
    import dataclasses

    from jaxwalk.simulate import DEFAULT_ERRORS, Gains

    errors = DEFAULT_ERRORS
    if args.push is not None:
        errors = dataclasses.replace(errors, push=tuple(args.push), push_time=1.0)
    gains = Gains(
        balance=not args.no_balance,
        footstep_correction=not args.no_footstep_correction,
        k_p=args.k_p,
        k_c=args.k_c,
        servo_kp=args.servo_kp,
        servo_kd=args.servo_kd,
        zmp_blend=args.zmp_blend,
    )
    return errors, gains


def _walk(args, robot, plan, stride: float, width: float):
    """Nominal plus ``--trials`` perturbed executions of a plan, as the options say."""
    from jaxwalk.simulate import execute

    errors, gains = _errors_and_gains(args)
    return execute(
        robot, plan, stride, width, steps=args.steps, trials=args.trials, errors=errors, gains=gains
    )


def _filmstrip(cmd: str, robot, arrays, path: Path, **kw) -> tuple[str | None, str | None]:
    """(the filmstrip's path, None), or (None, why) where there is no offscreen GL."""
    from jaxwalk.simulate import render_filmstrip

    try:
        return str(render_filmstrip(robot, arrays["qpos"], arrays["time"], path, **kw)), None
    except RuntimeError as e:
        print(f"jaxwalk {cmd}: no filmstrip: {e}", file=sys.stderr)
        return None, str(e)


def cmd_simulate(args) -> int:
    """Closed-loop execution of a case's best step in MuJoCo: sim.json, sim.npz, figures.

    CASE_DIR may also be a sweep folder: every case in it is simulated."""
    _check_sim_options(args)
    cases = _case_dirs("simulate", Path(args.case_dir))
    if cases is None:
        return 2
    root_out = Path(args.out) if args.out else None
    if args.start is not None and len(cases) > 1:
        raise InputError(f"--start: {args.case_dir} is a sweep folder; give one case folder")
    rc = 0
    for case_dir in cases:
        if root_out is None:  # another start than the best gets a folder of its own
            out = case_dir if args.start is None else case_dir / f"start_{args.start}"
        else:
            out = root_out / case_dir.name if len(cases) > 1 else root_out
        rc = max(rc, _simulate_case(args, case_dir, out))
    return rc


def _simulate_case(args, case_dir: Path, out: Path) -> int:
    import time

    from jaxwalk import io, records
    from jaxwalk.report import report_simulation

    opened = _open_case("simulate", args, case_dir)
    if opened is None:
        return 2
    plan, run, robot = opened
    cfg = run["config"]
    if args.start is not None:
        plan = _start_plan(case_dir, run, args.start)
    which = "best step" if args.start is None else f"start {args.start}"
    print(
        f"simulate {case_dir} ({which}, {float(plan['cost']):.3f} J planned): {args.steps} "
        f"steps, nominal + {args.trials} perturbed trials"
    )
    versions = _versions()  # before anything is written: the code that makes the numbers
    t0 = time.perf_counter()
    res, nominal = _walk(args, robot, plan, cfg["stride"], cfg["width"])
    out_folder(out)
    io.write_npz(out / "sim.npz", **nominal.arrays)
    film, error = _filmstrip("simulate", robot, nominal.arrays, out / "filmstrip.png")
    if error is not None:
        res["filmstrip_error"] = error
    res = {
        "case": case_dir.name,
        "start": args.start if args.start is not None else run["summary"]["best_index"],
        "stride": cfg["stride"],
        "width": cfg["width"],
        "step_time": cfg["step_time"],
        **res,
        "filmstrip": film,
        "wall_s_total": time.perf_counter() - t0,
        "versions": versions,
    }
    records.write_sim(out, res)
    for path in report_simulation(out):
        print(path)
    print(f"wrote {out / 'sim.json'} in {res['wall_s_total']:.1f} s")
    return 0 if not res["fell"] else 1


def _versions() -> dict:
    """The code and machine a walk ran on (run.json's ``versions``: commit, packages, CPU)."""
    from jaxwalk.search import _versions as versions

    return versions()


def _start_plan(case_dir: Path, run: dict, start: int) -> dict:
    """best.npz's arrays for start `start` of solutions.npz, from its control points."""
    from jaxwalk import io

    sol = io.read_npz(case_dir / "solutions.npz", ("ctrl", "converged", "cost"))
    n = len(sol["cost"])
    if not 0 <= start < n:
        raise InputError(f"--start must be in 0 .. {n - 1} (the starts of {case_dir}), got {start}")
    if not sol["converged"][start]:
        print(
            f"jaxwalk simulate: {case_dir}: warning: start {start} is not a certified minimum",
            file=sys.stderr,
        )
    setup_jax(x64=True)
    import numpy as np

    from jaxwalk.config import CaseConfig
    from jaxwalk.search import best_trajectory, prepare

    case = CaseConfig.from_dict(run["config"], source=str(case_dir / "run.json"))
    plan = best_trajectory(prepare(case), sol["ctrl"][start])
    return {k: np.asarray(v) for k, v in plan.items()}


def cmd_baseline(args) -> int:
    """The capture-point baseline for a case's gait, executed like the optimum: baseline.json."""
    import time

    _check_sim_options(args)
    case_dir = Path(args.case_dir)
    out = Path(args.out) if args.out else case_dir
    opened = _open_case("baseline", args, case_dir)
    if opened is None:
        return 2
    plan, run, robot = opened
    versions = _versions()  # before anything is written
    setup_jax(x64=True)
    import numpy as np

    from jaxwalk import io, records
    from jaxwalk.capture_point import baseline_plan
    from jaxwalk.config import CaseConfig
    from jaxwalk.report import report_simulation

    case = CaseConfig.from_dict(run["config"], source=str(case_dir / "run.json"))
    z_c = args.z_c if args.z_c is not None else float(np.mean(plan["com"][:, 2]))
    t0 = time.perf_counter()
    bplan, pattern, info = baseline_plan(case, z_c=z_c)
    print(
        f"baseline {case_dir}: capture-point gait, COM height {z_c:.3f} m, planned "
        f"{info['planned_cost']:.2f} J (optimum {float(plan['cost']):.2f} J)"
    )
    res, nominal = _walk(args, robot, bplan, case.stride, case.width)
    out_folder(out)
    io.write_npz(
        out / "baseline_plan.npz",
        **bplan,
        lipm_com=pattern.com,
        lipm_zmp=pattern.zmp,
        lipm_dcm=pattern.dcm,
        lipm_t=pattern.t,
    )
    io.write_npz(out / "baseline_sim.npz", **nominal.arrays)
    _filmstrip(
        "baseline",
        robot,
        nominal.arrays,
        out / "baseline_filmstrip.png",
        title="capture-point baseline, closed loop in MuJoCo",
    )
    doc = {
        "case": case_dir.name,
        "method": "capture point (DCM) walking pattern, Englsberger et al. 2011; IK joint "
        "trajectories; same stabiliser and simulation as jaxwalk simulate",
        "cost_per_step": res["executed_cost_per_step"],
        "cost_per_step_mean": res["executed_cost_mean"],
        **{k: v for k, v in res.items() if k not in ("executed_cost_per_step",)},
        "pattern": info,
        "optimal_planned_cost": float(plan["cost"]),
        "wall_s_total": time.perf_counter() - t0,
        "versions": versions,
    }
    records.write_baseline(out, doc)
    for path in report_simulation(out):
        print(path)
    print(f"wrote {out / 'baseline.json'}")
    return 0 if not res["fell"] else 1


class _Help(argparse.RawDescriptionHelpFormatter):
    """Show every option's default (unless its help says it), keep the examples' line breaks."""

    def _get_help_string(self, action):
        text = action.help or ""
        if action.default not in (None, False, argparse.SUPPRESS) and "(default" not in text:
            text += " (default: %(default)s)"
        return text


def _command(sub, name: str, summary: str, example: str, fn):
    c = sub.add_parser(
        name,
        help=summary,
        description=summary[0].upper() + summary[1:] + ".",
        epilog="example:\n  " + example,
        formatter_class=_Help,
    )
    c.set_defaults(fn=fn)
    return c


def cmd_walk(args) -> int:
    """Stand, start, N periodic steps, stop, stand, in MuJoCo: walk.json, walk.npz, filmstrip."""
    import time

    from jaxwalk import io, records
    from jaxwalk.simulate import load_plan, walk

    _check_sim_options(args)
    if not args.settle >= 0:
        raise InputError(f"--settle must be >= 0 s, got {args.settle}")
    if not args.weight_shift >= 0:
        raise InputError(f"--weight-shift must be >= 0 s, got {args.weight_shift}")
    case_dir = Path(args.case_dir)
    plan, run, robot = _load_case("walk", case_dir)
    cfg = run["config"]
    folder = Path(args.startstop) if args.startstop else case_dir.parent
    plans = {"periodic": plan}
    for kind in ("start", "stop"):
        step_dir = folder / f"{cfg['name']}_{kind}"
        if not (step_dir / "run.json").is_file():
            raise InputError(
                f"{step_dir}: missing run.json: no {kind} step for {case_dir} (write its sweep "
                f"with `jaxwalk startstop {case_dir}`, search it with `jaxwalk sweep`, and give "
                "its output folder as --startstop)"
            )
        plans[kind], step_run = load_plan(step_dir)
        scfg = step_run["config"]
        for key in ("robot", "width", "step_time"):
            if scfg[key] != cfg[key]:
                raise InputError(
                    f"{step_dir / 'run.json'}: key 'config.{key}' = {scfg[key]!r} differs from "
                    f"{case_dir}'s {cfg[key]!r}"
                )
    out = Path(args.out) if args.out else case_dir / "walk"
    versions = _versions()  # before anything is written
    errors, gains = _errors_and_gains(args)
    shifts, shift_checks = None, None
    if args.weight_shift > 0:
        from jaxwalk import double_support
        from jaxwalk.config import CaseConfig

        constraints = CaseConfig.from_dict(cfg).constraints
        try:
            shifts = double_support.for_walk(
                robot, plans["start"], plans["stop"], args.weight_shift, constraints
            )
        except ValueError as e:
            raise InputError(f"--weight-shift {args.weight_shift}: {e}") from None
        shift_checks = {
            side: double_support.check(robot, w, constraints)
            for side, w in zip(("before", "after"), shifts)
        }
        rule = max(c["dynamics_residual"] for c in shift_checks.values())
        print(
            f"  weight shifts ({args.weight_shift:g} s in double support): "
            f"{shifts[0].cost:.2f} J before the start step, {shifts[1].cost:.2f} J after the "
            f"stop step; MuJoCo C rule {rule:.1e} N"
        )
    print(
        f"walk {case_dir}: start ({float(plans['start']['cost']):.2f} J), {args.steps} periodic "
        f"steps ({float(plan['cost']):.2f} J each), stop ({float(plans['stop']['cost']):.2f} J); "
        f"nominal + {args.trials} perturbed trials"
    )
    t0 = time.perf_counter()
    res, nominal = walk(
        robot,
        plans,
        cfg["stride"],
        cfg["width"],
        steps=args.steps,
        trials=args.trials,
        errors=errors,
        settle=args.settle,
        gains=gains,
        weight_shifts=shifts,
    )
    out_folder(out)
    io.write_npz(out / "walk.npz", **nominal.arrays)
    if shifts is not None:
        from jaxwalk.report import weight_shift_figure

        arrays = [
            {**w.as_plan(), "wrench": w.wrench, "com": w.com, "share": w.share} for w in shifts
        ]
        for side, a in zip(("before", "after"), arrays):
            io.write_npz(out / f"weight_shift_{side}.npz", **a)
        fig = weight_shift_figure(*arrays, width=cfg["width"])
        io.save_figure(fig, out / "weight_shift.png")
    t_end = float(nominal.arrays["time"][-1]) if len(nominal.arrays["time"]) else 0.0
    film, video, error = None, None, "not rendered (--no-filmstrip)"
    if not args.no_filmstrip:
        film, error = _filmstrip(
            "walk", robot, nominal.arrays, out / "filmstrip.png", window=t_end, frames=10,
            title="stand, start, walk, stop in MuJoCo", follow=True,
        )  # fmt: skip
        if film is not None:
            from jaxwalk.simulate import render_video

            a = nominal.arrays
            video = str(render_video(robot, a["qpos"], a["time"], out / "walk.gif"))
    res = {
        "case": case_dir.name,
        "case_dir": str(case_dir),
        "startstop": str(folder),
        "stride": cfg["stride"],
        "width": cfg["width"],
        "step_time": cfg["step_time"],
        **res,
        "double_support_check": shift_checks,
        "filmstrip": film,
        "video": video,
        "filmstrip_error": error,
        "wall_s_total": time.perf_counter() - t0,
        "versions": versions,
    }
    path = records.write_walk(out, res)
    print(f"wrote {path} in {res['wall_s_total']:.1f} s")
    return 0 if not res["fell"] else 1


def cmd_export(args) -> int:
    """A case's best step, or a whole walk, on a uniform time grid for a controller:
    trajectory.csv / .npz."""
    if not args.rate > 0:
        raise InputError(f"--rate must be a sample rate > 0 Hz, got {args.rate}")
    _positive(args, "steps")
    case_dir = Path(args.case_dir)
    out = Path(args.out) if args.out else case_dir / "export"
    out_folder(out, create=False)
    setup_jax(x64=True)
    from jaxwalk.export import export_trajectory, export_walk, write_export

    is_walk = (case_dir / "walk.json").is_file()
    if is_walk:
        arrays = export_walk(case_dir, rate=args.rate)
    else:
        arrays = export_trajectory(case_dir, rate=args.rate, steps=args.steps)
    out_folder(out)
    for path in write_export(arrays, out):
        print(path)
    what = "the walk" if is_walk else f"{args.steps} step(s)"
    print(
        f"exported {what} of {case_dir}: {len(arrays['t'])} samples at "
        f"{args.rate:g} Hz (columns: docs/results.md, 'trajectory.csv')"
    )
    return 0


def cmd_startstop(args) -> int:
    """Write the sweep file of a periodic case's start and stop steps (jaxwalk.transitions)."""
    from jaxwalk import io
    from jaxwalk.transitions import start_stop_sweep

    case_dir = Path(args.case_dir)
    out = Path(args.out) if args.out else case_dir / "startstop.toml"
    if out.is_dir():
        raise InputError(f"{out}: is a folder; --out names the sweep file to write")
    text = start_stop_sweep(case_dir)
    setup_jax(x64=True)
    from jaxwalk.config import load_sweep
    from jaxwalk.search import prepare

    tmp = out.with_name(out.name + ".check")
    io.write_text(tmp, text)
    try:  # the boundary states checked as a sweep would check them, before the file exists
        for case in load_sweep(tmp):
            prepare(case, out)
    finally:
        tmp.unlink()
    io.write_text(out, text)
    print(f"wrote {out}: the start and stop steps of {case_dir}; search them with")
    print(f"  jaxwalk sweep {out} --out OUT")
    return 0


def main(argv=None) -> int:
    # Offscreen rendering (simulate's and baseline's filmstrips): MuJoCo picks its GL backend
    # when it is first imported, and building the parser imports it (the stabiliser's default
    # gains), so this comes first.
    os.environ.setdefault("MUJOCO_GL", "egl")
    p = argparse.ArgumentParser(
        prog="jaxwalk",
        description=__doc__.split("\n\n")[0].replace("\n", " "),
        epilog="`jaxwalk COMMAND --help` explains a command. Start with:\n"
        "  jaxwalk sweep sweeps/paper.toml --out out/paper\n  jaxwalk simulate out/paper/paper",
        formatter_class=_Help,
    )
    sub = p.add_subparsers(dest="cmd", required=True, metavar="COMMAND")
    s = _command(
        sub,
        "sweep",
        "global search (random starts, batched solve, float64 certificate) for every case of a "
        "sweep file; one folder per case, resumes where it stopped",
        "jaxwalk sweep sweeps/paper.toml --out out/paper --starts 64",
        cmd_sweep,
    )
    s.add_argument("config", metavar="CONFIG", help="TOML sweep file, e.g. sweeps/paper.toml")
    s.add_argument("--out", default="out", help="output folder (one subfolder per case)")
    s.add_argument("--starts", type=int, default=None, help="override n_starts of every case")
    s.add_argument("--seed", type=int, default=None, help="override seed of every case")
    s.add_argument(
        "--pool",
        type=int,
        default=64,
        help="lanes of the batched solve per device (refilled as starts finish; at least 4 "
        "wherever there are fewer starts). On a CPU the devices are one per core ($XLA_FLAGS' "
        "--xla_force_host_platform_device_count, or $JAXWALK_HOST_DEVICES, sets how many)",
    )
    s.add_argument(
        "--coordinator",
        metavar="HOST:PORT",
        help="run as one of several processes (jax.distributed): the address of process 0, the "
        "same for every process; with --num-processes and --process-id",
    )
    s.add_argument("--num-processes", type=int, help="how many processes run the sweep")
    s.add_argument("--process-id", type=int, help="this process: 0 ... --num-processes - 1")
    s.add_argument(
        "--distributed",
        action="store_true",
        help="run as one of several processes whose coordinator, count and id "
        "jax.distributed.initialize reads from the cluster's environment (SLURM, Open MPI)",
    )
    r = _command(
        sub,
        "report",
        "rebuild the figures and summary.md of every case under a folder from its saved files",
        "jaxwalk report out/paper",
        cmd_report,
    )
    r.add_argument("dir", metavar="DIR", help="a case folder, or a sweep folder of case folders")
    v = _command(
        sub,
        "verify",
        "re-check saved cases with MuJoCo C (mj_inverse, mj_jac, mj_kinematics): dynamics rule, "
        "cost and every constraint at the via points; writes verification.json",
        "jaxwalk verify out/paper",
        cmd_verify,
    )
    v.add_argument("dir", metavar="DIR", help="a case folder, or a sweep folder of case folders")
    m = _command(
        sub,
        "simulate",
        "walk a case's best step in closed loop in MuJoCo: the nominal model and perturbed "
        "trials; writes sim.json, sim.npz, figures and a filmstrip",
        "jaxwalk simulate out/paper/paper --steps 10 --trials 10",
        cmd_simulate,
    )
    _sim_options(m, "a case folder written by jaxwalk sweep, or a sweep folder (every case)")
    m.add_argument(
        "--start",
        type=int,
        default=None,
        help="walk this start of solutions.npz instead of the best one (another certified "
        "minimum, say); written into CASE_DIR/start_N/ unless --out is given",
    )
    bl = _command(
        sub,
        "baseline",
        "the capture-point (DCM) walking pattern for a case's stride, width and step time, "
        "executed like the optimum; writes baseline.json, and the summary compares the two",
        "jaxwalk baseline out/paper/paper --trials 10",
        cmd_baseline,
    )
    _sim_options(bl, "a case folder written by jaxwalk sweep (its gait and optimum)")
    bl.add_argument(
        "--z-c",
        type=float,
        default=None,
        help="COM height of the pattern, m (default: the optimum's mean COM height)",
    )
    b = _command(
        sub,
        "bench",
        "benchmarks, each side by side with its reference in one run, as JSON (and markdown) "
        "in --out",
        "jaxwalk bench search --starts 32 --out results/bench",
        cmd_bench,
    )
    b.add_argument(
        "what",
        choices=BENCH_WHAT,
        help="dynamics: batched inverse dynamics against MuJoCo C; search: the paper case's "
        "first starts, per start; peers: the same starts by IPOPT and SLSQP; stabiliser: "
        "closed-loop walks of --case's best step and its baseline over a grid of the ZMP "
        "stabiliser's gains; trip: where one loop trip of the batched solver spends its time "
        "(--starts lanes, default 64); compile: a sweep (--config) run --repeats times on a "
        "compilation cache that starts empty: what tracing and compiling cost its first and "
        "its later runs; devices: the search (--starts, default 16, --pool lanes per device) "
        "in a process per CPU device count (--devices), whether every start ends the same; "
        "newton: the search (--starts, default 16) in a process per --model-tol value, all "
        "Newton iterations on each step's model against ending them early; tighten: "
        "--against's certified points of --start-index solved again with the feasibility test "
        "at --tol",
    )
    b.add_argument("--out", default="out/bench", help="output folder")
    b.add_argument(
        "--starts",
        type=int,
        default=None,
        help="starts (dynamics: 500; search: the sweep's n_starts; peers: 8)",
    )
    b.add_argument(
        "--start-index",
        default=None,
        help="peers: the starts to solve by index instead of the first --starts (tighten: "
        "the starts of --against to tighten), "
        "comma-separated, ranges a-b inclusive (e.g. 0-23,126)",
    )
    b.add_argument("--via", type=int, default=48, help="dynamics: via points per start")
    b.add_argument(
        "--repeats",
        type=int,
        default=None,
        help="dynamics, trip: timed repeats (default 5); compile: runs of the sweep (default 2); "
        "devices: turns of the device counts (default 1)",
    )
    b.add_argument(
        "--config",
        default=None,
        help="search, peers, trip, devices: sweep file, its first case (default "
        "sweeps/paper.toml); compile: the sweep run (default sweeps/compile_bench.toml)",
    )
    b.add_argument(
        "--solvers",
        default="jaxwalk,ipopt,slsqp",
        help="peers: comma-separated solvers to run (ipopt needs pip install -e '.[peers]'; "
        "ipopt-from-jaxwalk: IPOPT warm-started at jaxwalk's final point of each start; "
        "jaxwalk-from-slsqp, jaxwalk-from-ipopt: jaxwalk warm-started at that peer's)",
    )
    b.add_argument(
        "--max-time", type=float, default=1800.0, help="peers: CPU seconds per start per peer"
    )
    b.add_argument(
        "--ipopt-hessian",
        choices=["limited-memory", "exact"],
        default="limited-memory",
        help="peers: IPOPT's Lagrangian Hessian (exact: compiles for minutes once)",
    )
    b.add_argument(
        "--ipopt-option",
        action="append",
        metavar="NAME=VALUE",
        default=None,
        help="peers: a further IPOPT option, repeatable, e.g. --ipopt-option "
        "limited_memory_max_history=100 (recorded with each start it solved)",
    )
    b.add_argument(
        "--jobs",
        type=int,
        default=1,
        help="peers: starts solved at once, one process each; stabiliser: walks at once",
    )
    b.add_argument(
        "--case", default=None, help="stabiliser: the case folder whose best step is walked"
    )
    b.add_argument("--k-p", default="0.5,1,2", help="stabiliser: ZMP gains k_p to try, 1/s")
    b.add_argument(
        "--k-c", default="1.5,2,3,6", help="stabiliser: COM gains k_c to try (those > k_p), 1/s"
    )
    b.add_argument(
        "--servo-kp",
        default=None,
        help="stabiliser: servo position gains to try, N m/rad (default: simulate's)",
    )
    b.add_argument(
        "--servo-kd",
        default=None,
        help="stabiliser: servo velocity gains to try, N m s/rad (default: simulate's)",
    )
    b.add_argument(
        "--zmp-blend",
        default=None,
        help="stabiliser: ZMP blend durations after a support change to try, s (default: "
        "simulate's)",
    )
    b.add_argument(
        "--footstep-correction",
        default="on",
        help="stabiliser: the footstep correction (simulate's Gains) on, off, or on,off (both)",
    )
    b.add_argument("--steps", type=int, default=10, help="stabiliser: steps per walk")
    b.add_argument(
        "--trials", type=int, default=10, help="stabiliser: perturbed walks per setting and plan"
    )
    b.add_argument(
        "--against",
        default=None,
        help="search: an earlier solutions.npz of the same case and seed, compared start by "
        "start; tighten: the run whose certified points are tightened",
    )
    b.add_argument(
        "--tol",
        type=float,
        default=1e-6,
        help="tighten: the feasibility test in every group's own unit (the case's: 1e-3)",
    )
    b.add_argument(
        "--model-tol",
        default=None,
        help="search: the solver's model_tol in place of the case's; newton: the values to "
        "compare, comma-separated (default 0,0.001)",
    )
    b.add_argument(
        "--devices",
        default=None,
        help="devices: CPU device counts to compare ($JAXWALK_HOST_DEVICES of each run, default "
        "1,2); compile: the device count of each run, one run per entry (default: --repeats "
        "runs at the machine's default)",
    )
    b.add_argument(
        "--pool",
        default="64",
        help="search: lanes per device of the batched solve (refilled); a list (8,16,32,64) "
        "runs the search once per size and writes pool.json, pool.md and pool.png; compile: "
        "the --pool of every run of the sweep",
    )
    wk = _command(
        sub,
        "walk",
        "stand, start, N periodic steps, stop and stand in closed loop in MuJoCo: a periodic "
        "case's best step with its start and stop steps (jaxwalk startstop, then jaxwalk "
        "sweep); nominal and perturbed trials; writes walk.json, walk.npz, a filmstrip and "
        "walk.gif",
        "jaxwalk walk results/paper/paper --startstop results/startstop --steps 10 --trials 10",
        cmd_walk,
    )
    _sim_options(wk, "a periodic case folder written by jaxwalk sweep")
    wk.add_argument(
        "--startstop",
        default=None,
        help="the sweep folder holding CASE_start/ and CASE_stop/ (default: CASE_DIR's parent)",
    )
    wk.add_argument(
        "--no-filmstrip",
        action="store_true",
        help="do not render the filmstrip and the video (no GL needed)",
    )
    wk.add_argument(
        "--settle",
        type=float,
        default=1.0,
        help="seconds the controller holds the last phase's final references before the final "
        "COM speed and stopping place are measured",
    )
    wk.add_argument(
        "--weight-shift",
        type=float,
        default=1.0,
        help="seconds of double support before the start step (the weight moves from both "
        "feet onto the stance foot) and after the stop step (back onto both); 0: none, the walk "
        "starts and ends on one foot",
    )
    ex = _command(
        sub,
        "export",
        "write a case's best step, or a whole walk from standing to standing, on a uniform time "
        "grid for a controller: joint angles, rates, accelerations, feed-forward torques, COM, "
        "COM velocity, ZMP and contact forces, as CSV and NPZ (columns in docs/results.md); a "
        "periodic case as consecutive mirrored steps",
        "jaxwalk export results/paper/paper --rate 500 --steps 4",
        cmd_export,
    )
    ex.add_argument(
        "case_dir",
        metavar="CASE_OR_WALK",
        help="a case folder (jaxwalk sweep) or a walk folder (jaxwalk walk: the planned walk, "
        "weight shifts included; --steps does not apply)",
    )
    ex.add_argument("--rate", type=float, default=500.0, help="samples per second, Hz")
    ex.add_argument(
        "--steps", type=int, default=2, help="consecutive steps (1 for a fixed-configuration step)"
    )
    ex.add_argument("--out", default=None, help="output folder (default: CASE_DIR/export)")
    ss = _command(
        sub,
        "startstop",
        "write the sweep file of a periodic case's start step (from standing, the right sole "
        "beside the left, into the gait) and stop step (out of it, to standing): "
        "fixed-configuration steps searched by jaxwalk sweep",
        "jaxwalk startstop results/paper/paper --out sweeps/paper_startstop.toml",
        cmd_startstop,
    )
    ss.add_argument("case_dir", metavar="CASE_DIR", help="a periodic case folder (jaxwalk sweep)")
    ss.add_argument(
        "--out", default=None, help="the sweep file to write (default: CASE_DIR/startstop.toml)"
    )
    c = _command(
        sub,
        "check",
        "print a robot and check its batched dynamics against MuJoCo C on random states",
        "jaxwalk check --robot assets/biped12/robot.toml",
        cmd_check,
    )
    c.add_argument(
        "--robot", default="biped12", help="a robot name under assets/, or a robot.toml path"
    )
    args = p.parse_args(argv)
    try:
        return args.fn(args)
    except InputError as e:
        print(f"jaxwalk {args.cmd}: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
