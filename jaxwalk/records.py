"""The JSON records of a run: one typed schema for ``run.json``, ``sweep.json``, ``sim.json`` and
``baseline.json``, and the only functions that write or read them.

Each record is a `TypedDict` (its keys, their types, which are required: docs/results.md's
contract plus what jaxwalk itself reads back). ``write_*`` checks a record before it writes it
(atomically), so no writer can produce a file that a reader rejects; ``read_*`` checks it after
it reads it, so a hand-edited, truncated or foreign file fails with one `InputError` that names
the file and the key, instead of a KeyError deep in a figure. Keys beyond the schema are kept
(results.md: add fields freely, never rename).

Who writes what: `search.run_case` run.json, `search.run_sweep` sweep.json, ``jaxwalk
simulate`` sim.json, ``jaxwalk baseline`` baseline.json; `report`, `studies`, `library`,
`simulate`, `verify` and the command line read them through this module.
"""

# no `from __future__ import annotations`: Python 3.11 reads NotRequired only from real
# annotations, not from strings
import types
import typing
from pathlib import Path
from typing import Any, NotRequired, TypedDict

import numpy as np

from jaxwalk import io
from jaxwalk.io import InputError

Number = float  # a JSON number: int or float (never bool), see `_check`


# ---- run.json -------------------------------------------------------------------------------


class ConfigRecord(TypedDict):
    """``config``: the resolved case (`CaseConfig.to_dict`, every default filled in)."""

    name: str
    robot: str  # a name under assets/ or a path that resolves from anywhere
    stride: Number  # m
    width: Number  # m
    step_time: Number  # s
    n_ctrl: int
    n_via: int
    n_starts: int
    seed: int
    init: str
    periodic: bool
    constraints: dict[str, Any]
    solver: dict[str, Any]
    warm_starts: NotRequired[int]
    # a fixed-configuration step (periodic false) only: q (12 rad, or null: free), qd (rad/s),
    # qdd (rad/s^2), swing_x (m, or null: -stride / +stride)
    start_state: NotRequired[dict[str, Any]]
    end_state: NotRequired[dict[str, Any]]


class RobotRecord(TypedDict):
    """``robot``: the model as it was solved."""

    mjcf: str  # relative to the repository root, or absolute
    stance_site: str
    swing_site: str
    leg_joints: list[str]
    mass: Number  # kg
    speed_limit: NotRequired[list[Number]]
    torque_limit: NotRequired[list[list[Number]]]
    angle_limit: NotRequired[list[list[Number]]]
    sole: NotRequired[dict[str, Any]]  # rear, front, half_width (m); polygon [[x, y], ...]


class IterationsRecord(TypedDict):
    outer: int
    inner: int
    evaluations: NotRequired[int]
    evaluations_max: NotRequired[int]


class TimingRecord(TypedDict):
    wall_s: Number
    compile_s: Number
    solve_s: Number
    iterations: IterationsRecord
    device: str
    dtype: str
    per_start_s: NotRequired[Number]
    per_converged_s: NotRequired[Number | None]


class StrategyRecord(TypedDict):
    n_starts: int
    n_converged: int
    rate: Number
    best_cost: Number | None


class MarginRecord(TypedDict):
    max_violation: Number
    unit: str
    between_via_points: NotRequired[Number]
    min_margin: NotRequired[Number]


class SummaryRecord(TypedDict):
    """``summary``: what the search found (`search._summary`)."""

    n_converged: int
    best_cost: Number | None  # J, exact eq. 5
    best_index: int  # -1 where none converged
    cost_of_transport: Number | None
    versions: dict[str, Any]  # jaxwalk, jax, mujoco, commit, machine
    convergence: NotRequired[dict[str, StrategyRecord]]
    converged_cost: NotRequired[dict[str, Number] | None]
    warm_start: NotRequired[dict[str, Any]]
    n_failed: NotRequired[int]
    n_stopped_on_test: NotRequired[int]
    n_stopped_on_budget: NotRequired[int]  # linearisations or multiplier updates ran out
    n_stalled: NotRequired[int]  # no step left before either (SQP steps only; `stop_counts`)
    certificate_of_best: NotRequired[dict[str, Number]]
    ik_solved: NotRequired[int]
    constraint_margins: NotRequired[dict[str, MarginRecord]]
    trajectory_index: NotRequired[int]
    verification: NotRequired[dict[str, Any]]


class RunRecord(TypedDict):
    """``DIR/<case>/run.json``; written last, so its presence marks a complete case."""

    config: ConfigRecord
    robot: RobotRecord
    timing: TimingRecord
    summary: SummaryRecord
    machine: NotRequired[dict[str, Any]]


def stop_counts(solutions: dict, solver: dict) -> dict[str, int]:
    """How the starts of a search stopped, from `solutions.npz`'s arrays (``stopped_on_test``,
    ``failed``, ``evaluations``, ``outer``) and the case's ``solver`` settings: on the solver's
    certificate test, on a budget (``max_evals`` linearisations, or ``max_outer`` multiplier
    updates under the augmented Lagrangian), stalled (SQP steps: no step left at the point,
    the damping at its cap or no predicted decrease, before either budget), or failed. The four
    counts add up to the number of starts."""
    test = np.asarray(solutions["stopped_on_test"], dtype=bool)
    failed = np.asarray(solutions["failed"], dtype=bool)
    evals, outer = np.asarray(solutions["evaluations"]), np.asarray(solutions["outer"])
    budget = evals >= solver["max_evals"]
    if not solver.get("sqp_rounds", 0):  # the SQP steps do not use max_outer
        budget |= outer >= solver["max_outer"]
    rest = ~test & ~failed
    return {
        "n_stopped_on_test": int(test.sum()),
        "n_stopped_on_budget": int((rest & budget).sum()),
        "n_stalled": int((rest & ~budget).sum()),
        "n_failed": int(failed.sum()),
    }


# ---- sweep.json -----------------------------------------------------------------------------


class SweepRecord(TypedDict):
    """``DIR/sweep.json``: the sweep a folder holds, so `jaxwalk report` can rebuild its study."""

    config_path: str | None
    study: str | None  # "np_study", "library" or None
    cases: list[str]  # case folder names, in the file's order
    # s, the wall time of the last `jaxwalk sweep` run that solved any of its cases, written
    # when it ends (absent while it runs and in older files; a run that finds every case
    # complete keeps it). Its cases share pools side by side, so this, not the sum of their
    # run.json wall_s, is what the sweep took.
    wall_s: NotRequired[Number]


# ---- sim.json, baseline.json ----------------------------------------------------------------


class TrialsSummaryRecord(TypedDict):
    n: int
    n_fell: int
    n_walked_all_steps: int
    cost_per_step_median: Number | None
    cost_per_step_min: NotRequired[Number | None]
    cost_per_step_max: NotRequired[Number | None]
    relative_cost_error_median: NotRequired[Number | None]


class WalkRecord(TypedDict):
    """What `simulate.execute` returns: the nominal walk, the trials and the settings."""

    planned_cost: Number  # J
    steps_completed: int
    fell: bool
    fell_time: Number | None
    executed_cost_mean: Number | None  # J per step
    relative_cost_error: NotRequired[Number | None]
    motor_cost_per_step: NotRequired[list[Number]]
    zmp_tracking_error: NotRequired[dict[str, Any]]
    com_tracking_error: NotRequired[dict[str, Any]]
    advance_per_step: NotRequired[Number | None]
    placement_error_max: NotRequired[Number | None]
    model_error_factors: NotRequired[dict[str, Any]]
    trials: list[dict[str, Any]]
    trials_summary: TrialsSummaryRecord
    settings: dict[str, Any]
    wall_s: NotRequired[Number]
    filmstrip_error: NotRequired[str]


class SimRecord(WalkRecord):
    """``sim.json``: the optimum walked by ``jaxwalk simulate``."""

    case: str
    start: int | None
    stride: Number
    width: Number
    step_time: Number
    executed_cost_per_step: list[Number]
    filmstrip: str | None
    wall_s_total: Number


class BaselineRecord(WalkRecord):
    """``baseline.json``: the capture-point baseline walked by ``jaxwalk baseline``."""

    case: str
    method: str
    cost_per_step: list[Number]
    cost_per_step_mean: Number | None
    pattern: dict[str, Any]
    optimal_planned_cost: Number
    wall_s_total: Number


# ---- walk.json ------------------------------------------------------------------------------


class PhaseRecord(TypedDict):
    kind: str  # "weight_shift", "start", "periodic" or "stop"
    start_s: Number
    end_s: Number
    planned_cost: Number  # J
    executed_cost: Number | None  # J; null where the walk fell before the phase ended


class StandToStandRecord(TypedDict):
    """``walk.json``: stand, start, periodic steps, stop, stand, by ``jaxwalk walk``
    (`simulate.walk`): the nominal walk's keys, ``trials`` (one such dict per perturbed walk,
    with its ``seed``), ``trials_summary`` and ``settings``."""

    case: str
    case_dir: NotRequired[str]  # the periodic case's folder, as given (newer files)
    startstop: str
    stride: Number
    width: Number
    step_time: Number
    fell: bool
    fell_time: Number | None
    steps_completed: int  # start, periodic and stop steps walked
    periodic_steps_completed: int
    phases: list[PhaseRecord]
    final_com_speed: Number | None  # m/s after settling; null where the walk did not end
    stop_position_error: Number | None  # m, final COM from the plan's, horizontal
    weight_shift_s: NotRequired[Number]  # s of double support before and after (0: none)
    settle_s: Number
    settle_cost: Number  # J
    zmp_tracking_error: dict[str, Any]
    placement_error_max: Number | None
    model_error_factors: dict[str, Any]
    trials: list[dict[str, Any]]
    trials_summary: dict[str, Any]
    settings: dict[str, Any]
    wall_s: Number
    double_support_check: NotRequired[dict[str, Any] | None]  # double_support.check, before/after
    filmstrip: str | None
    video: NotRequired[str | None]  # walk.gif, the nominal walk in real time (newer files)
    filmstrip_error: str | None
    wall_s_total: Number


# ---- checking -------------------------------------------------------------------------------


def _kind(tp) -> str:
    """A type as a reader of an error message knows it."""
    if tp is Any:
        return "anything"
    if typing.is_typeddict(tp):
        return "an object"
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        return " or ".join(_kind(a) for a in typing.get_args(tp))
    if origin is list:
        return "a list"
    if origin is dict:
        return "an object"
    return {float: "a number", int: "an integer", str: "a string", bool: "true or false"}.get(
        tp, "null" if tp is type(None) else getattr(tp, "__name__", str(tp))
    )


def _problem(value, tp, key: str) -> tuple[str, str] | None:
    """(the key, what is wrong there) where `value` fails to be a `tp`, or None if it is one.
    What is wrong is "missing" or "expected ..., found ..."."""
    if tp is Any:
        return None
    origin = typing.get_origin(tp)
    expected = (key, f"expected {_kind(tp)}, found {_json_kind(value)}")
    if origin in (typing.Union, types.UnionType):
        fails = [_problem(value, a, key) for a in typing.get_args(tp)]
        if any(f is None for f in fails):
            return None
        deeper = [f for f in fails if f[0] != key]  # an object of the union's with a bad field
        return deeper[0] if deeper else expected
    if typing.is_typeddict(tp):
        if not isinstance(value, dict):
            return expected
        for k in sorted(tp.__required_keys__):
            if k not in value:
                return (_join(key, k), "missing")
        for k, sub in typing.get_type_hints(tp).items():
            if k in value and (p := _problem(value[k], sub, _join(key, k))):
                return p
        return None
    if origin is list:
        if not isinstance(value, list):
            return expected
        (sub,) = typing.get_args(tp)
        for i, v in enumerate(value):
            if p := _problem(v, sub, f"{key}[{i}]"):
                return p
        return None
    if origin is dict:
        if not isinstance(value, dict):
            return expected
        sub = typing.get_args(tp)[1]
        for k, v in value.items():
            if p := _problem(v, sub, _join(key, k)):
                return p
        return None
    ok = {
        float: lambda v: isinstance(v, (int, float)) and not isinstance(v, bool),
        int: lambda v: isinstance(v, int) and not isinstance(v, bool),
        bool: lambda v: isinstance(v, bool),
        str: lambda v: isinstance(v, str),
        type(None): lambda v: v is None,
    }[tp](value)
    return None if ok else expected


def _message(path, problem: tuple[str, str]) -> str:
    key, what = problem
    if not key:
        return f"{path}: {what.replace('an object', 'a JSON object', 1)}"
    return f"{path}: lacks key '{key}'" if what == "missing" else f"{path}: key '{key}': {what}"


def _join(key: str, k: str) -> str:
    return f"{key}.{k}" if key else str(k)


def _json_kind(v) -> str:
    if v is None:
        return "null"
    if isinstance(v, bool):
        return "true or false"
    if isinstance(v, (int, float)):
        return f"the number {v!r}"
    if isinstance(v, str):
        return f"the string {v!r}" if len(v) < 40 else "a string"
    return {list: "a list", dict: "an object"}.get(type(v), type(v).__name__)


def check(record: Any, schema: type, path: Path | str) -> Any:
    """`record` if it is a `schema`, else InputError "PATH: key 'a.b': expected ..." (or
    "PATH: lacks key 'a.b'")."""
    if p := _problem(record, schema, ""):
        raise InputError(_message(path, p))
    return record


def _write(path: Path, record: Any, schema: type) -> Path:
    doc = io.to_jsonable(record)  # the file as a reader will see it (NaN -> null, arrays -> lists)
    if p := _problem(doc, schema, ""):  # a writer's bug, not the user's input: write nothing
        raise TypeError(f"refusing to write a {schema.__name__}: {_message(path, p)}")
    return io.write_json(path, doc)


def _read(path: Path, schema: type) -> Any:
    return check(io.read_json(path), schema, path)


# ---- the files ------------------------------------------------------------------------------


def write_run(case_dir: Path | str, record: RunRecord) -> Path:
    return _write(Path(case_dir) / "run.json", record, RunRecord)


def read_run(case_dir: Path | str) -> RunRecord:
    """A case folder's run.json, checked (InputError naming the file and key)."""
    return _read(Path(case_dir) / "run.json", RunRecord)


def write_sweep(out: Path | str, record: SweepRecord) -> Path:
    return _write(Path(out) / "sweep.json", record, SweepRecord)


def read_sweep(out: Path | str) -> SweepRecord:
    return _read(Path(out) / "sweep.json", SweepRecord)


def write_sim(folder: Path | str, record: SimRecord) -> Path:
    return _write(Path(folder) / "sim.json", record, SimRecord)


def read_sim(folder: Path | str) -> SimRecord:
    return _read(Path(folder) / "sim.json", SimRecord)


def write_walk(folder: Path | str, record: StandToStandRecord) -> Path:
    return _write(Path(folder) / "walk.json", record, StandToStandRecord)


def read_walk(folder: Path | str) -> StandToStandRecord:
    return _read(Path(folder) / "walk.json", StandToStandRecord)


def write_baseline(folder: Path | str, record: BaselineRecord) -> Path:
    return _write(Path(folder) / "baseline.json", record, BaselineRecord)


def read_baseline(folder: Path | str) -> BaselineRecord:
    return _read(Path(folder) / "baseline.json", BaselineRecord)


def case_complete(case_dir: Path | str) -> bool:
    """True iff run.json, solutions.npz and best.npz exist and run.json parses with a
    ``summary``. The sweep writes run.json last, so this marks a finished case (a rerun skips
    it). A complete case whose run.json was damaged since is not rerun over: its reader
    (`read_run`) names the file and key."""
    case_dir = Path(case_dir)
    if not all((case_dir / name).is_file() for name in io.CASE_FILES):
        return False
    try:
        run = io.read_json(case_dir / "run.json")
    except (OSError, ValueError):
        return False
    return isinstance(run, dict) and "summary" in run


def read_case(case_dir: Path | str) -> dict[str, Any]:
    """Load a case folder.

    Returns:
        ``{"dir": Path, "run": RunRecord, "solutions": {key: array}, "best": {key: array}}``.

    Raises:
        FileNotFoundError: the folder or one of ``io.CASE_FILES`` is missing (the message names
            it); InputError: a file does not parse or lacks a key (named).
    """
    case_dir = Path(case_dir)
    if not case_dir.is_dir():
        raise io.MissingInput(f"{case_dir}: no such case folder")
    missing = [name for name in io.CASE_FILES if not (case_dir / name).is_file()]
    if missing:
        raise io.MissingInput(
            f"{case_dir}: case folder lacks {', '.join(missing)}"
            " (an interrupted sweep? rerun it to complete the case)"
        )
    return {
        "dir": case_dir,
        "run": read_run(case_dir),
        "solutions": io.read_npz(case_dir / "solutions.npz"),
        "best": io.read_npz(case_dir / "best.npz", io.BEST_KEYS),
    }
