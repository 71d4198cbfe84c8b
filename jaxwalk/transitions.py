"""Start and stop steps of a periodic gait: fixed-configuration steps (IV-B) into and out of it.

The periodic step (left stance, swing sole from x = -l to +l) is entered by a *start step* and
left by a *stop step*, both left stance, in the same frame:

- start: from standing still with the right sole beside the left (x = 0, angles chosen by the
  search) to the periodic step's state at t_f (swing sole at +l), after which the periodic
  right-stance step (the mirror of the stored one) follows;
- stop: from the periodic step's state at t = 0 (swing sole at -l, the state the mirrored
  right-stance step ends in) to standing still with the right sole beside the left (x = 0,
  angles chosen by the search).

Standing still in single support puts the COM over the stance sole (the ZMP of a robot at rest
is its COM's projection), so both standing poses carry the weight on the left foot; shifting it
between the feet needs a double-support phase, which jaxwalk does not plan yet.

`start_stop_sweep` writes these two cases as a sweep file, to be searched by `jaxwalk sweep`.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from jaxwalk import io, records, spline
from jaxwalk.config import CaseConfig


def boundary_states(ctrl, n_ctrl: int, step_time: float):
    """(q, qd, qdd) at t = 0 and at t_f of a step's control points (12, Np): two tuples of (12,)."""
    ctrl = np.asarray(ctrl, np.float64)
    m = spline.boundary_matrix(n_ctrl, step_time)  # float64 here, whatever jax is set to
    return tuple(tuple(m @ ctrl[:, sl].T) for sl in (slice(0, 3), slice(n_ctrl - 3, n_ctrl)))


def _vector(v) -> str:
    return "[" + ", ".join(repr(float(x)) for x in v) + "]"


def _table(name: str, values: dict) -> list[str]:
    lines = [f"[{name}]"]
    for k, v in values.items():
        if v is None:  # TOML has no null: a missing key takes the default
            continue
        if isinstance(v, bool):
            lines.append(f"{k} = {'true' if v else 'false'}")
        elif isinstance(v, (list, tuple, np.ndarray)):
            lines.append(f"{k} = {_vector(v)}")
        elif isinstance(v, str):
            lines.append(f'{k} = "{v}"')
        else:
            lines.append(f"{k} = {v!r}")
    return lines


def start_stop_sweep(case_dir) -> str:
    """The sweep file (TOML text) of the start and stop steps of a periodic case's best step.

    The cases inherit the periodic case's robot, width, step time, control points, via points,
    starts, seed, initial guess, constraints and solver settings; they are named
    ``<case>_start`` and ``<case>_stop``.

    Raises:
        InputError: the folder is not a complete periodic case (naming the file and key).
    """
    case_dir = Path(case_dir)
    run = records.read_run(case_dir)
    case = CaseConfig.from_dict(run["config"], source=str(case_dir / "run.json"))
    if not case.periodic:
        raise io.InputError(
            f"{case_dir / 'run.json'}: key 'config.periodic' is false: start and stop steps are "
            "made for a periodic gait"
        )
    best = io.read_npz(case_dir / "best.npz", ("ctrl", "cost"))
    (q0, qd0, qdd0), (qf, qdf, qddf) = boundary_states(best["ctrl"], case.n_ctrl, case.step_time)
    d = case.to_dict()
    shared = {
        k: d[k] for k in ("robot", "width", "step_time", "n_ctrl", "n_via", "n_starts", "seed")
    }
    lines = [
        f"# Start and stop steps of the periodic gait of {case_dir} (its best step, "
        f"{float(best['cost']):.3f} J),",
        "# written by `jaxwalk startstop`; search them with `jaxwalk sweep`.",
        "# The boundary states below are that step's states at t_f (end of the start step) and",
        "# at t = 0 (start of the stop step); the standing poses are chosen by the search.",
        *(f"{k} = {v!r}" if not isinstance(v, str) else f'{k} = "{v}"' for k, v in shared.items()),
        f'init = "{case.init}"',
        "periodic = false",
        "",
        *_table("constraints", d["constraints"]),
        "",
        *_table("solver", d["solver"]),
        "",
        "[[case]]",
        f'name = "{case.name}_start"',
        *_table("case.start_state", {"swing_x": 0.0}),
        *_table("case.end_state", {"q": qf, "qd": qdf, "qdd": qddf, "swing_x": float(case.stride)}),
        "",
        "[[case]]",
        f'name = "{case.name}_stop"',
        *_table(
            "case.start_state",
            {"q": q0, "qd": qd0, "qdd": qdd0, "swing_x": -float(case.stride)},
        ),
        *_table("case.end_state", {"swing_x": 0.0}),
        "",
    ]
    return "\n".join(lines)
