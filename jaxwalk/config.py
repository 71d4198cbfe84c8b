"""Sweep configuration: TOML files under ``sweeps/`` become a list of frozen ``CaseConfig``.

Config is data. Every default lives in the dataclasses below; a sweep file only says what differs.
Everything is checked here, before anything is compiled, and every problem is reported as one
``ConfigError`` whose message names the file, the case and the key.

Layout of a sweep file::

    # top-level keys: defaults for every case (CaseConfig field names)
    robot = "biped12"
    step_time = 0.8

    [constraints]            # Constraints fields
    friction = 0.6

    [solver]                 # Solver fields
    max_evals = 1000

    [[case]]                 # one table per case
    name = "paper"           # required, unique, a safe folder name
    stride = 0.30

    [case.constraints]       # merged key by key over the top-level [constraints]
    zmp_margin = 0.02

A file without any ``[[case]]`` is one case named after the file's stem.

A ``[grid]`` table turns every case into the Cartesian product of the listed values (first key
outermost); ``name`` is a format string over the grid keys, so every grid point is its own case
folder::

    [grid]
    name = "np{n_ctrl:02d}_seed{seed}"
    n_ctrl = [6, 8, 10, 12]
    seed = [0, 1, 2]

A ``[study]`` table names what the sweep's cases are for, so that ``jaxwalk sweep`` and
``jaxwalk report`` also write the study's own files (``kind = "np_study"`` or ``"library"``).

TOML has no null: leave ``knee_range`` out to use the model's knee limits.

A fixed-configuration step (``periodic = false``, the paper's section IV-B) gives its boundary
states in ``[case.start_state]`` and ``[case.end_state]`` (`BoundaryState`): joint angles ``q``
(leave it out and the search chooses them), rates ``qd`` and accelerations ``qdd`` (zero by
default), and where the swing sole stands, ``swing_x``::

    [[case]]
    name = "start"
    periodic = false
    [case.start_state]       # standing: angles free, at rest, feet side by side
    swing_x = 0.0
    [case.end_state]         # the periodic gait's state at t_f
    q = [0.0, 0.1, ...]      # 12 angles, robot.leg_joints order, rad
    qd = [...]
    swing_x = 0.3
"""

from __future__ import annotations

import dataclasses
import difflib
import math
import os
import re
import tomllib
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

from jaxwalk.io import InputError

__all__ = [
    "INIT_STRATEGIES",
    "CaseConfig",
    "ConfigError",
    "Constraints",
    "Solver",
    "STUDIES",
    "check_against_robot",
    "load_study",
    "load_sweep",
]

INIT_STRATEGIES = ("line", "arc")
"""Initial-guess strategies: ``line`` (the paper's straight line between start and end
configuration) and ``arc`` (IK along a lifted swing-foot arc, our stand-in for the paper's RRT)."""

DTYPES = ("float32", "float64")


class ConfigError(InputError):
    """An invalid sweep file or value. The message names the file, the case and the key."""


@dataclasses.dataclass(frozen=True)
class Constraints:
    """Constraint settings (problem.md, paper eq. 9-16). Lengths in m.

    Attributes:
        knee_distance: least 3-D distance between the knee centres, m (eq. 10).
        ankle_distance: least 3-D distance between the ankle centres, m (eq. 10).
        floor_clearance: h_c, height of the virtual floor between the footprints, m (eq. 12).
        floor_ramp: length of the linear ramps of the virtual floor, m.
        footprint_margin: the start and end footprints, where the virtual floor is 0, are grown
            by this much on every side, m.
        friction: mu, friction coefficient of the friction cone (eq. 13).
        torsion_radius: kappa, effective radius for the torsional friction, m (eq. 13).
        zmp_margin: the sole rectangle is shrunk by this much on each side for the ZMP
            constraint, m (eq. 14).
        speed_scale: multiplies the robot's joint speed limits.
        torque_scale: multiplies the robot's joint torque limits.
        knee_range: optional ``(lo, hi)`` knee angle limit in rad that replaces the model's
            (the paper used an artificially restrictive knee range, Section V); ``None`` keeps
            the model's limit.
    """

    knee_distance: float = 0.10
    ankle_distance: float = 0.10
    floor_clearance: float = 0.03
    floor_ramp: float = 0.05
    footprint_margin: float = 0.01
    friction: float = 0.6
    torsion_radius: float = 0.05
    zmp_margin: float = 0.02
    speed_scale: float = 1.0
    torque_scale: float = 1.0
    knee_range: tuple[float, float] | None = None


@dataclasses.dataclass(frozen=True)
class Solver:
    """Augmented-Lagrangian solver settings and the certificate's tolerances.

    Attributes:
        max_evals: budget of every start: linearisations (evaluations of the constraints and
            their exact Jacobian) before it stops uncertified. Measured on the first 32 starts of
            the paper case (results/bench/search.md): certified starts took 161-821, median 550.
        max_outer: multiplier and penalty updates at most.
        max_inner: steps per inner minimisation before the multipliers are updated.
        tol: feasibility tolerance of the certificate, each constraint group in its own unit
            (m, rad, rad/s, N m, N) at the via points.
        stat_tol: stationarity tolerance of the certificate (`certify`: scaled NLP units).
        comp_tol: complementarity tolerance of the certificate.
        dtype: ``"float64"`` (default) or ``"float32"``, the solve's floating-point type. The
            Newton systems of the stiff rows need float64; the certificate is always float64.
        cost_samples: samples per step of the dense grid on which the exact cost is
            integrated (>= 200).
        penalty_init: the augmented Lagrangian's first penalty (scaled rows: a violation of 1
            weighs penalty_init / 2 against the cost in J). It decides which minimum a start
            reaches: a small first penalty lets the cost shape the early path before the
            penalty grows to the feasibility it needs. On the first 64 starts of the paper case
            (results/bench/penalty.md) 0.1 certified 64 with 63 in the 6.38-6.46 J minima and
            none in the 11-14 J ones, where 10 certified 63 with 43 and 14; it takes about
            50 % more linearisations per start. Runs made before this setting was recorded
            used 10 (`LEGACY_PENALTY_INIT`).
        model_tol: the Newton iterations on every step's linearised model end once the model
            is minimised to it (`solver.model_step`), which skips most of their Gram matrices;
            0 takes all 5. On the first 32 starts of the paper case, 1e-3 (the default)
            certified all 32 as 0 did, in the same minima (median 6.4505 J both), with 1 %
            more linearisations at 1.21x the speed per linearisation: the solve 1.19x faster
            (results/bench/newton); on the first 16 of `sweeps/gaits.toml`'s short quick
            step 16 and 16, median 4.2939 J both (results/bench/newton/short_quick). Runs
            whose run.json has no ``solver.model_tol`` used 0 (`LEGACY_MODEL_TOL`).
        violation_decrease: at each multiplier update the penalty grows tenfold unless the
            (complementarity-aware) violation fell below this fraction of its previous value:
            smaller grows the penalty sooner. 0.5 (ALGENCAN's) took 37 % fewer linearisations
            on the first 32 paper starts with the same best and median, but on the short quick
            step sent 12 of 16 starts to its second minimum instead of 5; 0.7 did that too
            (results/bench/penalty_growth). Runs whose run.json has no
            ``solver.violation_decrease`` used 0.9 (`LEGACY_VIOLATION_DECREASE`).
        solve_tol: the solver's own feasibility test, each group in its own unit (default
            1e-6, or ``tol`` where that is tighter; ``None``: ``tol``). The solver goes on
            until its iterate meets it; the certificate still judges at ``tol``. With 1e-3 the
            solver stopped at the first multiplier update whose point was within 1e-3, and
            where a row with a large multiplier was met only to that (the swing sole's
            orientation at 3e-4 rad), the cost rested on the slack: the paper case's best
            certified point at 1e-3, 6.3077 J, solved again to 1e-6 certified at 6.5224 J, and
            every point below 6.43 J but two moved to 6.52-6.97 J (results/bench/tighten).
            Runs whose run.json has no ``solver.solve_tol``, or null, used ``tol``
            (`LEGACY_SOLVE_TOL`).
        sqp_rounds: 0 (the default): the augmented Lagrangian's inner minimisations and
            multiplier updates. R > 0: SQP steps instead (`solver.Settings.sqp_rounds`): every
            step's QP solved by R rounds of multipliers, its multipliers kept, the penalty
            starting at penalty_init and raised to 1 / (KKT residual). Opt-in: measured on
            the paper case in the README ("SQP steps"), not the default.
    """

    max_evals: int = 1000
    max_outer: int = 60
    max_inner: int = 40
    tol: float = 1e-3
    stat_tol: float = 1e-4
    comp_tol: float = 1e-4
    dtype: str = "float64"
    cost_samples: int = 401
    penalty_init: float = 0.1
    model_tol: float = 1e-3
    violation_decrease: float = 0.9
    solve_tol: float | None = 1e-6
    sqp_rounds: int = 0


@dataclasses.dataclass(frozen=True)
class BoundaryState:
    """A fixed-configuration step's state at t = 0 (``start_state``) or t_f (``end_state``).

    Three control points per joint follow from (q, qd, qdd) at each boundary (IV-B); where ``q``
    is left free, two follow from (qd, qdd) and the angles are decision variables, started from
    inverse kinematics of a random pelvis pose as in the periodic search.

    Attributes:
        q: 12 joint angles, rad, ``robot.leg_joints`` order (left leg, then right), or ``None``:
            chosen by the search, with the swing sole flat on its footprint.
        qd: 12 joint rates, rad/s.
        qdd: 12 joint accelerations, rad/s^2.
        swing_x: x of the swing sole point on its footprint, m (at y = -width); ``None``:
            -stride at the start, +stride at the end, as in the periodic step.
    """

    q: tuple[float, ...] | None = None
    qd: tuple[float, ...] = (0.0,) * 12
    qdd: tuple[float, ...] = (0.0,) * 12
    swing_x: float | None = None


LEGACY_PENALTY_INIT = 10.0
"""The first penalty of every run whose run.json has no ``solver.penalty_init`` (before commit
db174d5 it was fixed at 10): `CaseConfig.from_dict` reads such a record as what it ran."""

LEGACY_MODEL_TOL = 0.0
"""The `Solver.model_tol` of every run whose run.json has no ``solver.model_tol`` (before
commit 50f4d1e every step took all its Newton iterations), read back as what it ran."""

LEGACY_VIOLATION_DECREASE = 0.9
"""The `Solver.violation_decrease` of every run whose run.json has no
``solver.violation_decrease`` (it was fixed at 0.9 in `search.settings_of`), read back as what
it ran."""

LEGACY_SOLVE_TOL = None
"""The `Solver.solve_tol` of every run whose run.json has no ``solver.solve_tol`` (before commit
7dfd529 the solver's feasibility test was the certificate's ``tol``), read back as what it ran."""


@dataclasses.dataclass(frozen=True)
class CaseConfig:
    """One case of a sweep: one gait, one global search. Its name is its output folder.

    Attributes:
        name: case name, a safe folder name (letters, digits, ``.``, ``_``, ``-``).
        robot: a robot name under ``assets/`` or a path to a ``robot.toml``.
        stride: l, the swing sole moves from x = -l to x = +l, m.
        width: w, lateral distance between the soles, m.
        step_time: t_f, duration of one step (single support), s.
        n_ctrl: Np, B-spline control points per joint (>= 6).
        n_via: N_v, via points at which the path constraints are enforced (>= 2).
        n_starts: starts of the global search (>= 1).
        seed: seed of the random start configurations.
        init: initial-guess strategy, one of ``INIT_STRATEGIES``.
        periodic: periodic gait (eq. 19); ``False``: a step between the given boundary states
            (``start_state``, ``end_state``).
        warm_starts: this many of the ``n_starts`` starts are taken from the best converged
            solutions of the nearest complete case of the same sweep folder that differs only in
            gait (stride, width, step time); 0: all starts random.
        constraints: constraint settings.
        solver: solver settings.
        start_state: the state at t = 0 of a fixed-configuration step (``periodic = false``).
        end_state: its state at t_f.
    """

    name: str
    robot: str = "biped12"
    stride: float = 0.30
    width: float = 0.18
    step_time: float = 0.8
    n_ctrl: int = 12
    n_via: int = 48
    n_starts: int = 500
    seed: int = 0
    init: str = "arc"
    periodic: bool = True
    warm_starts: int = 0
    constraints: Constraints = Constraints()
    solver: Solver = Solver()
    start_state: BoundaryState = BoundaryState()
    end_state: BoundaryState = BoundaryState()

    def swing_x(self) -> tuple[float, float]:
        """x of the swing sole point at t = 0 and t_f, m."""
        a, b = self.start_state.swing_x, self.end_state.swing_x
        return (-self.stride if a is None else a, self.stride if b is None else b)

    def to_dict(self) -> dict[str, Any]:
        """The resolved config as JSON-able data (``config`` in run.json).

        Nested tables stay nested (``constraints``, ``solver``); ``knee_range`` is a list or
        ``None``.
        """
        d = dataclasses.asdict(self)
        knee_range = d["constraints"]["knee_range"]
        if knee_range is not None:
            d["constraints"]["knee_range"] = list(knee_range)
        if self.periodic:  # a periodic step has no boundary states: its records stay as they were
            del d["start_state"], d["end_state"]
        else:
            for b in ("start_state", "end_state"):
                d[b] = {k: (list(v) if isinstance(v, tuple) else v) for k, v in d[b].items()}
        return d

    @classmethod
    def from_dict(cls, d: Mapping[str, Any], *, source: str = "config") -> CaseConfig:
        """Rebuild a case from ``to_dict()`` output (e.g. run.json's ``config``), checked as a
        sweep file would be. Missing keys take their defaults, except in a ``solver`` table
        without ``penalty_init``, ``model_tol``, ``violation_decrease`` or ``solve_tol``, which
        is an older run's: `LEGACY_PENALTY_INIT`, `LEGACY_MODEL_TOL`,
        `LEGACY_VIOLATION_DECREASE`, `LEGACY_SOLVE_TOL`.

        Args:
            d: mapping as written by ``to_dict``.
            source: named in error messages.

        Raises:
            ConfigError: unknown key, wrong type or impossible value.
        """
        d = dict(d)
        if "name" not in d:
            raise ConfigError(f"{source}: missing required key 'name'")
        if isinstance(d.get("solver"), Mapping):
            legacy = {
                "penalty_init": LEGACY_PENALTY_INIT,
                "model_tol": LEGACY_MODEL_TOL,
                "violation_decrease": LEGACY_VIOLATION_DECREASE,
                "solve_tol": LEGACY_SOLVE_TOL,
            }
            d["solver"] = {**legacy, **d["solver"]}
        name = _check_value(_CASE_RULES, "name", d.pop("name"), source)
        where = f"{source}: case '{name}'"
        return _check_case(_build(name, _parse_table(d, where)), set(d), where)


# --- checkers: each takes a raw TOML value, returns it normalised or raises _Bad -------------


class _Bad(Exception):
    """A value failed a check; the message lacks the location, which the caller adds."""


Check = Callable[[Any], Any]


def _show(v: Any) -> str:
    if isinstance(v, (int, float)) and not isinstance(v, bool):
        return repr(v)
    return f"{v!r} ({type(v).__name__})"


def _bounds(v: float, gt: float | None, ge: float | None, lt: float | None, note: str) -> None:
    tail = f" ({note})" if note else ""
    if gt is not None and not v > gt:
        raise _Bad(f"must be > {gt!r}, got {v!r}{tail}")
    if ge is not None and not v >= ge:
        raise _Bad(f"must be >= {ge!r}, got {v!r}{tail}")
    if lt is not None and not v < lt:
        raise _Bad(f"must be < {lt!r}, got {v!r}{tail}")


def _number(
    *, gt: float | None = None, ge: float | None = None, lt: float | None = None, note: str = ""
) -> Check:
    def check(v: Any) -> float:
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise _Bad(f"must be a number, got {_show(v)}")
        if not math.isfinite(v):
            raise _Bad(f"must be finite, got {v!r}")
        _bounds(v, gt, ge, lt, note)
        return float(v)

    return check


def _integer(*, ge: int | None = None, lt: int | None = None, note: str = "") -> Check:
    def check(v: Any) -> int:
        if isinstance(v, bool) or not isinstance(v, int):
            raise _Bad(f"must be an integer, got {_show(v)}")
        _bounds(v, None, ge, lt, note)
        return v

    return check


def _choice(*options: str) -> Check:
    def check(v: Any) -> str:
        if not isinstance(v, str) or v not in options:
            allowed = ", ".join(repr(o) for o in options)
            raise _Bad(f"must be one of {allowed}, got {_show(v)}")
        return v

    return check


def _string(v: Any) -> str:
    if not isinstance(v, str) or not v:
        raise _Bad(f"must be a non-empty string, got {_show(v)}")
    return v


def _boolean(v: Any) -> bool:
    if not isinstance(v, bool):
        raise _Bad(f"must be true or false, got {_show(v)}")
    return v


_NAME_RE = re.compile(r"[A-Za-z0-9][A-Za-z0-9._-]{0,99}")


def _name(v: Any) -> str:
    if not isinstance(v, str) or not _NAME_RE.fullmatch(v):
        raise _Bad(
            f"must be a safe folder name (a letter or digit, then letters, digits, '.', '_', '-';"
            f" at most 100 characters), got {_show(v)}"
        )
    return v


def _knee_range(v: Any) -> tuple[float, float] | None:
    if v is None:  # only from to_dict() data: TOML has no null
        return None
    if not (
        isinstance(v, (list, tuple))
        and len(v) == 2
        and all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in v)
        and all(math.isfinite(x) for x in v)
    ):
        raise _Bad(f"must be [lo, hi] (two finite numbers, rad), got {_show(v)}")
    lo, hi = float(v[0]), float(v[1])
    if not lo < hi:
        raise _Bad(f"must be [lo, hi] with lo < hi, got [{lo!r}, {hi!r}]")
    return (lo, hi)


def _joint_vector(v: Any) -> tuple[float, ...]:
    if not (
        isinstance(v, (list, tuple))
        and all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in v)
        and all(math.isfinite(x) for x in v)
    ):
        raise _Bad(f"must be a list of 12 finite numbers (robot.leg_joints order), got {_show(v)}")
    if len(v) != 12:
        raise _Bad(
            f"must have 12 entries, one per leg joint (robot.leg_joints order), got {len(v)}"
        )
    return tuple(float(x) for x in v)


def _free_or_joints(v: Any) -> tuple[float, ...] | None:
    return None if v is None else _joint_vector(v)  # None only from to_dict() data


def _optional_number(v: Any) -> float | None:
    return None if v is None else _number()(v)


_BOUNDARY_RULES: dict[str, Check] = {
    "q": _free_or_joints,
    "qd": _joint_vector,
    "qdd": _joint_vector,
    "swing_x": _optional_number,
}

_CONSTRAINT_RULES: dict[str, Check] = {
    "knee_distance": _number(ge=0),
    "ankle_distance": _number(ge=0),
    "floor_clearance": _number(ge=0),
    "floor_ramp": _number(ge=0),
    "footprint_margin": _number(ge=0),
    "friction": _number(gt=0),
    "torsion_radius": _number(gt=0),
    "zmp_margin": _number(ge=0),
    "speed_scale": _number(gt=0),
    "torque_scale": _number(gt=0),
    "knee_range": _knee_range,
}

_SOLVER_RULES: dict[str, Check] = {
    "max_evals": _integer(ge=1),
    "stat_tol": _number(gt=0),
    "comp_tol": _number(gt=0),
    "max_outer": _integer(ge=1),
    "max_inner": _integer(ge=1),
    "tol": _number(gt=0),
    "dtype": _choice(*DTYPES),
    "cost_samples": _integer(ge=200, note="problem.md: at least 200 samples per step"),
    "penalty_init": _number(gt=0),
    "model_tol": _number(ge=0),
    "violation_decrease": _number(gt=0, lt=1),
    "solve_tol": lambda v: None if v is None else _number(gt=0)(v),  # None only from to_dict
    "sqp_rounds": _integer(ge=0),
}

_CASE_RULES: dict[str, Check] = {
    "name": _name,
    "robot": _string,
    "stride": _number(ge=0),
    "width": _number(gt=0),
    "step_time": _number(gt=0),
    "n_ctrl": _integer(
        ge=6, note="each boundary fixes 3 control points of a cubic B-spline per joint"
    ),
    "n_via": _integer(
        ge=4,
        note="the via points include t = 0 and t = step_time, and the floor rows need two "
        "between them",
    ),
    "n_starts": _integer(ge=1),
    "seed": _integer(ge=0, lt=2**32),
    "init": _choice(*INIT_STRATEGIES),
    "periodic": _boolean,
    "warm_starts": _integer(ge=0),
}

STUDIES = ("np_study", "library")
"""Sweep-level studies (``[study] kind``): ``np_study`` (best cost against control points per
joint, Fig. 8) and ``library`` (a gait library over stride and step time)."""

# Case keys a [grid] may vary: the scalar ones.
_GRID_KEYS = (
    "robot",
    "stride",
    "width",
    "step_time",
    "n_ctrl",
    "n_via",
    "n_starts",
    "seed",
    "init",
)

# sub-table name -> (dataclass, rules)
_TABLES: dict[str, tuple[type, dict[str, Check]]] = {
    "constraints": (Constraints, _CONSTRAINT_RULES),
    "solver": (Solver, _SOLVER_RULES),
    "start_state": (BoundaryState, _BOUNDARY_RULES),
    "end_state": (BoundaryState, _BOUNDARY_RULES),
}


# --- parsing ------------------------------------------------------------------------------


def _suggest(key: str, table: str | None) -> str:
    """A ' (did you mean ...?)' hint for an unknown key found in ``table`` (None: top level)."""
    own = _TABLES[table][1] if table else {**_CASE_RULES, **_TABLES}
    close = difflib.get_close_matches(key, list(own), n=1, cutoff=0.6)
    if close:
        return f" (did you mean '{_dotted(table, close[0])}'?)"
    # The key exists, but in another table: most often a key written after a [table] header.
    homes = [None, *_TABLES]
    for home in homes:
        if home != table and key in (_TABLES[home][1] if home else _CASE_RULES):
            where = f"[{home}]" if home else "the top level or a [[case]]"
            pitfall = "; in TOML every key after a table header belongs to that table"
            pitfall = pitfall if table else ""
            return f" (did you mean '{_dotted(home, key)}'? it belongs in {where}{pitfall})"
    everything = [*_CASE_RULES, *(f"{t}.{k}" for t, (_, rules) in _TABLES.items() for k in rules)]
    close = difflib.get_close_matches(_dotted(table, key), everything, n=1, cutoff=0.6)
    return f" (did you mean '{close[0]}'?)" if close else ""


def _dotted(table: str | None, key: str) -> str:
    return f"{table}.{key}" if table else key


def _check_value(
    rules: Mapping[str, Check], key: str, value: Any, where: str, table: str | None = None
) -> Any:
    if key not in rules:
        raise ConfigError(f"{where}: unknown key '{_dotted(table, key)}'{_suggest(key, table)}")
    try:
        return rules[key](value)
    except _Bad as e:
        raise ConfigError(f"{where}: key '{_dotted(table, key)}' {e}") from None


def _parse_table(raw: Mapping[str, Any], where: str) -> dict[str, Any]:
    """Check the keys of one table (top level or one case, ``name`` already removed).

    Returns the given keys only, normalised; sub-tables as nested dicts.
    """
    out: dict[str, Any] = {}
    for key, value in raw.items():
        if key in _TABLES:
            if not isinstance(value, dict):
                raise ConfigError(
                    f"{where}: key '{key}' must be a table [{key}], got {_show(value)}"
                )
            rules = _TABLES[key][1]
            out[key] = {k: _check_value(rules, k, v, where, key) for k, v in value.items()}
        elif key == "name":
            raise ConfigError(f"{where}: key 'name' belongs in a [[case]] table")
        else:
            out[key] = _check_value(_CASE_RULES, key, value, where)
    return out


def _build(name: str, settings: Mapping[str, Any]) -> CaseConfig:
    settings = dict(settings)
    solver = settings.get("solver", {})
    if "solve_tol" not in solver and solver.get("tol", Solver.tol) < Solver.solve_tol:
        # the default feasibility test is never looser than a tighter certificate's
        settings["solver"] = {**solver, "solve_tol": solver["tol"]}
    tables = {t: cls(**settings.pop(t, {})) for t, (cls, _) in _TABLES.items()}
    return CaseConfig(name=name, **settings, **tables)


def _check_case(case: CaseConfig, given: set[str], where: str) -> CaseConfig:
    """What one key's rule cannot see: boundary states belong to fixed-configuration steps; the
    solver's feasibility test is no looser than the certificate's."""
    s = case.solver
    if s.solve_tol is not None and s.solve_tol > s.tol:
        raise ConfigError(
            f"{where}: key 'solver.solve_tol' = {s.solve_tol:g} is looser than 'solver.tol' = "
            f"{s.tol:g}: the solver would stop at points the certificate rejects"
        )
    if case.periodic:
        for b in ("start_state", "end_state"):
            if b in given:
                raise ConfigError(
                    f"{where}: key '{b}' belongs to a fixed-configuration step; the periodic "
                    "step's boundaries follow from each other (eq. 19): set periodic = false"
                )
    return case


def _merge(defaults: Mapping[str, Any], over: Mapping[str, Any]) -> dict[str, Any]:
    merged = {**defaults, **over}
    for t in _TABLES:
        merged[t] = {**defaults.get(t, {}), **over.get(t, {})}
    return merged


def _read_toml(path: Path) -> dict[str, Any]:
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ConfigError(f"{path}: no such sweep file") from None
    except IsADirectoryError:
        raise ConfigError(f"{path}: is a folder, not a sweep file") from None
    except (OSError, UnicodeDecodeError) as e:
        raise ConfigError(f"{path}: cannot read: {e}") from None
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:  # the message gives line and column
        raise ConfigError(f"{path}: TOML syntax error: {e}") from None


def load_sweep(
    path: str | os.PathLike[str], *, starts: int | None = None, seed: int | None = None
) -> list[CaseConfig]:
    """Read and check a sweep file.

    Args:
        path: the TOML file (layout in the module docstring).
        starts: if given (``--starts``), replaces ``n_starts`` of every case.
        seed: if given (``--seed``), replaces ``seed`` of every case.

    Returns:
        The cases in file order, every default filled in.

    Raises:
        ConfigError: missing file, TOML syntax error, unknown key (with a suggestion), wrong
            type or impossible value; the message names the file, the case and the key.
    """
    path = Path(path)
    raw = _read_toml(path)
    cases_raw = raw.pop("case", None)
    grid = _parse_grid(raw.pop("grid", None), path)
    _parse_study(raw.pop("study", None), path)
    defaults = _parse_table(raw, str(path))

    if cases_raw is None:
        try:
            stem = _name(path.stem)
        except _Bad as e:
            raise ConfigError(
                f"{path}: a file without [[case]] is one case named after the file, but the"
                f" name {e}; add a [[case]] table with a name"
            ) from None
        cases_raw = [{"name": stem}]
    elif not (
        cases_raw and isinstance(cases_raw, list) and all(isinstance(c, dict) for c in cases_raw)
    ):
        raise ConfigError(f"{path}: key 'case' must be one or more [[case]] tables")

    overrides: dict[str, Any] = {}
    for option, key, value in (("--starts", "n_starts", starts), ("--seed", "seed", seed)):
        if value is not None:
            try:
                overrides[key] = _CASE_RULES[key](value)
            except _Bad as e:
                raise ConfigError(f"command line: {option} {e}") from None

    if grid is not None:
        cases_raw = _expand_grid(cases_raw, grid, path)
    cases: list[CaseConfig] = []
    seen: dict[str, int] = {}
    for i, case_raw in enumerate(cases_raw, start=1):
        case_raw = dict(case_raw)
        if "name" not in case_raw:
            raise ConfigError(f"{path}: case #{i}: missing required key 'name'")
        name = _check_value(_CASE_RULES, "name", case_raw.pop("name"), f"{path}: case #{i}")
        # Folder names: 'Fast' and 'fast' collide on case-insensitive file systems.
        if name.casefold() in seen:
            raise ConfigError(
                f"{path}: case #{i}: key 'name' {name!r} is already used by case"
                f" #{seen[name.casefold()]}; case names must be unique (they are folder names)"
            )
        seen[name.casefold()] = i
        settings = _merge(defaults, _parse_table(case_raw, f"{path}: case '{name}'"))
        case = _check_case(
            _build(name, {**settings, **overrides}),
            {t for t in _TABLES if settings.get(t)},
            f"{path}: case '{name}'",
        )
        if case.warm_starts > case.n_starts:
            raise ConfigError(
                f"{path}: case '{name}': key 'warm_starts' = {case.warm_starts} is more than "
                f"its n_starts = {case.n_starts}"
                + (" (set by --starts)" if "n_starts" in overrides else "")
            )
        cases.append(case)
    return cases


def _parse_grid(grid: Any, path: Path) -> dict[str, Any] | None:
    if grid is None:
        return None
    if not isinstance(grid, dict):
        raise ConfigError(f"{path}: key 'grid' must be a table [grid]")
    grid = dict(grid)
    template = grid.pop("name", None)
    if not isinstance(template, str):
        raise ConfigError(
            f"{path}: [grid] needs key 'name', a format string over the grid keys such as"
            ' "np{n_ctrl}_seed{seed}", so that every grid point has its own folder'
        )
    if not grid:
        raise ConfigError(f"{path}: [grid] lists no values (e.g. n_ctrl = [6, 8, 10])")
    values: dict[str, list] = {}
    for key, vals in grid.items():
        if key not in _GRID_KEYS:
            raise ConfigError(
                f"{path}: [grid] key '{key}' cannot be varied; a grid varies one of"
                f" {', '.join(_GRID_KEYS)}"
            )
        if not (isinstance(vals, list) and vals):
            raise ConfigError(f"{path}: key 'grid.{key}' must be a non-empty list")
        values[key] = [_check_value(_CASE_RULES, key, v, str(path), "grid") for v in vals]
    try:
        template.format(**{k: v[0] for k, v in values.items()}, case="case")
    except (KeyError, IndexError, ValueError) as e:
        raise ConfigError(
            f"{path}: key 'grid.name' {template!r} is not a format string over the grid keys"
            f" {', '.join(values)} (and {{case}}): {e!r}"
        ) from None
    return {"name": template, "values": values}


def _expand_grid(cases_raw: list[dict], grid: dict[str, Any], path: Path) -> list[dict]:
    """Every case times every grid point; grid values override the case's own."""
    import itertools

    keys = list(grid["values"])
    out = []
    for case_raw in cases_raw:
        for point in itertools.product(*grid["values"].values()):
            values = dict(zip(keys, point))
            name = grid["name"].format(**values, case=case_raw.get("name", "case"))
            out.append({**case_raw, **values, "name": name})
    return out


def _parse_study(study: Any, path: Path) -> dict[str, Any] | None:
    if study is None:
        return None
    if not isinstance(study, dict):
        raise ConfigError(f"{path}: key 'study' must be a table [study]")
    unknown = set(study) - {"kind"}
    if unknown:
        raise ConfigError(
            f"{path}: unknown key 'study.{sorted(unknown)[0]}' (a [study] has 'kind')"
        )
    kind = study.get("kind")
    if kind not in STUDIES:
        raise ConfigError(
            f"{path}: key 'study.kind' must be one of {', '.join(STUDIES)}, got {_show(kind)}"
        )
    return {"kind": kind}


def load_study(path: str | os.PathLike[str]) -> str | None:
    """The sweep file's ``[study] kind``, or None (checked as ``load_sweep`` checks it)."""
    path = Path(path)
    study = _parse_study(_read_toml(path).get("study"), path)
    return study["kind"] if study else None


def check_against_robot(
    case: CaseConfig,
    *,
    leg_reach: float,
    hip_half_width: float,
    sole_half_width: float,
    knee_limits: tuple[float, float],
    path: str | os.PathLike[str] | None = None,
) -> None:
    """Reject a case that the robot cannot walk, before anything compiles.

    These are necessary conditions only (passing them does not make a case feasible):

    - reach: at t = 0 both soles are flat on the floor, the stance sole point at (0, 0, 0) and
      the swing sole point at (-stride, -width, 0) (at t_f, (+stride, -width, 0): the same
      distance). The chain swing sole -> swing hip -> stance hip -> stance sole bounds their
      distance, so it requires
      ``sqrt(stride**2 + width**2) <= 2 * leg_reach + 2 * hip_half_width``.
    - feet: ``width > 2 * sole_half_width``; otherwise the soles overlap sideways as the swing
      foot passes the stance foot.
    - ZMP: ``constraints.zmp_margin < sole_half_width``; otherwise the shrunk ZMP rectangle is
      empty.
    - knee: ``constraints.knee_range`` may only restrict the model's knee limits:
      ``knee_limits[0] <= lo < hi <= knee_limits[1]``.

    Args:
        case: the case to check.
        leg_reach: the largest distance from a hip joint centre to that leg's sole point, m
            (biped12, straight leg: thigh + shank + ankle to sole = 0.40 + 0.40 + 0.10). An
            upper bound is fine: it only weakens the check.
        hip_half_width: half the distance between the two hip joint centres, m (biped12: 0.09).
        sole_half_width: half the width of the sole rectangle, m (biped12: 0.0475).
        knee_limits: the model's knee angle range ``(lo, hi)``, rad.
        path: the sweep file, named in the message (optional).

    Raises:
        ConfigError: naming the case and the key.
    """
    where = f"{path}: case '{case.name}'" if path is not None else f"case '{case.name}'"
    x0, x1 = case.swing_x()
    far, key = max((abs(x0), "start_state.swing_x"), (abs(x1), "end_state.swing_x"))
    if case.periodic or getattr(case, key.split(".")[0]).swing_x is None:
        key = "stride"
    distance = math.hypot(far, case.width)
    reach = 2.0 * leg_reach + 2.0 * hip_half_width
    if distance > reach:
        raise ConfigError(
            f"{where}: key '{key}' = {far if key != 'stride' else case.stride!r} is out of the"
            f" legs' reach: the soles are sqrt(x^2 + width^2) = {distance:.3f} m apart at a"
            f" boundary of the step, more than 2 * leg_reach + 2 * hip_half_width = {reach:.3f} m"
        )
    if not case.width > 2.0 * sole_half_width:
        raise ConfigError(
            f"{where}: key 'width' must be > 2 * sole half width = {2.0 * sole_half_width:.4f} m"
            f" (the feet would overlap), got {case.width!r}"
        )
    c = case.constraints
    if not c.zmp_margin < sole_half_width:
        raise ConfigError(
            f"{where}: key 'constraints.zmp_margin' must be < the sole half width"
            f" {sole_half_width:.4f} m (the ZMP rectangle would be empty), got {c.zmp_margin!r}"
        )
    if c.knee_range is not None:
        lo, hi = c.knee_range
        mlo, mhi = float(knee_limits[0]), float(knee_limits[1])
        if lo < mlo or hi > mhi:
            raise ConfigError(
                f"{where}: key 'constraints.knee_range' = [{lo!r}, {hi!r}] rad contradicts the"
                f" model's knee limits [{mlo!r}, {mhi!r}] rad: it may only restrict them"
            )
