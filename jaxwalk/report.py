"""Figures and ``summary.md`` of a case, rebuilt from its saved files alone.

``report_dir(out_dir)`` rewrites, in every case folder under ``out_dir``, the paper's figures
(``histogram.png`` Fig. 7 top, ``knee_speed.png`` Fig. 4, ``swing_foot.png`` Fig. 5,
``com_zmp.png`` Fig. 6) and ``summary.md``, from ``run.json``, ``solutions.npz`` and
``best.npz`` (results.md). It never imports the solver or jax; figures are drawn on
``matplotlib.figure.Figure`` objects (the Agg renderer, no pyplot, no global backend state).
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.figure import Figure
from matplotlib.patches import Polygon
from matplotlib.ticker import MaxNLocator

from jaxwalk import io, records, tables
from jaxwalk.config import CaseConfig
from jaxwalk.tables import fmt as _fmt
from jaxwalk.tables import get as _get

__all__ = [
    "FIGURES",
    "ReportError",
    "com_zmp_figure",
    "histogram_figure",
    "knee_speed_figure",
    "report_case",
    "report_dir",
    "report_simulation",
    "sim_cost_figure",
    "sim_tracking_figure",
    "simulation_markdown",
    "summary_markdown",
    "swing_foot_figure",
    "weight_shift_figure",
]

FIGURES = ("histogram.png", "knee_speed.png", "swing_foot.png", "com_zmp.png")
DPI = 120
GRAVITY = 9.81  # m/s^2; only for a cost of transport that run.json lacks

# Fields the figures cannot do without, per file. Everything else is optional.
_REQUIRED = {
    "run.json": (
        "config.stride",
        "config.width",
        "config.step_time",
        "config.constraints.zmp_margin",
        "robot.sole.rear",
        "robot.sole.front",
        "robot.sole.half_width",
        "summary",
    ),
    "solutions.npz": ("cost", "converged"),
    "best.npz": (
        "t",
        "qvel",
        "zmp",
        "com",
        "swing_sole",
        "swing_corners",
        "floor_x",
        "floor_z",
        "leg_dofs",
    ),
}


class ReportError(io.InputError):
    """A case folder's files lack a field the report needs; the message names file and field."""


def _check_fields(case: Mapping[str, Any]) -> None:
    sources = dict(zip(_REQUIRED, (case["run"], case["solutions"], case["best"]), strict=True))
    missing = [
        f"{name} lacks '{field}'"
        for name, fields in _REQUIRED.items()
        for field in fields
        if _get(sources[name], field) is None
    ]
    if missing:
        raise ReportError(f"{case['dir']}: " + "; ".join(missing))


# --- figures ------------------------------------------------------------------------------


def histogram_figure(
    cost: np.ndarray,
    converged: np.ndarray,
    *,
    init: np.ndarray | None = None,
    baseline_cost: float | None = None,
    title: str = "",
) -> Figure:
    """Histogram of the converged starts' costs (paper Fig. 7 top), the best one marked.

    Args:
        cost: (S,) exact energy per step of every start, J (NaN where failed).
        converged: (S,) bool.
        init: optional (S,) strategy name of each start; the histogram is then stacked by
            strategy, each labelled with its convergence count.
        baseline_cost: optional cost of the capture-point controller's gait, J, drawn dashed.
        title: prefix of the title (the case name).
    """
    cost = np.asarray(cost, dtype=float)
    ok = np.asarray(converged, dtype=bool) & np.isfinite(cost)
    fig = Figure(figsize=(7.5, 4.5))
    ax = fig.add_subplot()
    if ok.any():
        edges = np.histogram_bin_edges(cost[ok], bins=int(np.clip(2 * np.sqrt(ok.sum()), 10, 40)))
        if init is not None:
            init = np.asarray(init).astype(str)
            names = list(dict.fromkeys(init.tolist()))  # first-seen order
            groups = [cost[ok & (init == s)] for s in names]
            labels = [
                f"{s}: {g.size}/{np.sum(init == s)} converged"
                for s, g in zip(names, groups, strict=True)
            ]
            ax.hist(groups, bins=edges, stacked=True, label=labels, edgecolor="white", lw=0.5)
        else:
            ax.hist(cost[ok], bins=edges, label="converged starts", edgecolor="white", lw=0.5)
        best = int(np.flatnonzero(ok)[np.argmin(cost[ok])])
        label = f"best: {cost[best]:.2f} J (start {best})"
        ax.axvline(cost[best], color="red", lw=1.8, label=label)
    else:
        ax.text(0.5, 0.5, "no converged starts", transform=ax.transAxes, ha="center", va="center")
    if baseline_cost is not None:
        ax.axvline(
            baseline_cost,
            color="green",
            ls="--",
            lw=1.8,
            label=f"capture-point controller: {baseline_cost:.2f} J",
        )
    ax.yaxis.set_major_locator(MaxNLocator(integer=True))
    ax.set_xlabel("energy per step (J)")
    ax.set_ylabel("number of starts")
    ax.set_title(f"{title}: costs of converged starts, {int(ok.sum())}/{cost.size} converged")
    ax.grid(alpha=0.3)
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize="small", loc="best")
    return fig


def _knee_indices(leg_joints: Sequence[str] | None) -> tuple[int, int]:
    """(swing, stance) leg_joints index of the knees: right (swing) and left (stance)."""
    if leg_joints is not None and len(leg_joints) == 12:
        knees = [i for i, n in enumerate(leg_joints) if "knee" in n.lower()]
        if len(knees) == 2 and knees[0] < 6 <= knees[1]:
            return knees[1], knees[0]
    return 9, 3  # hip (3 joints), knee, ankle (2): the 4th joint of each leg


def knee_speed_figure(
    t: np.ndarray,
    qvel: np.ndarray,
    leg_dofs: np.ndarray,
    *,
    leg_joints: Sequence[str] | None = None,
    speed_limit: Sequence[float] | None = None,
    title: str = "",
) -> Figure:
    """Swing and stance knee speed over the step, with the speed limits (paper Fig. 4).

    Args:
        t: (K,) time, s.
        qvel: (K, nv) whole-model velocities.
        leg_dofs: (12,) dof index into qvel of each leg joint (left leg first).
        leg_joints: optional (12,) joint names, for the legend.
        speed_limit: optional (12,) effective speed limits, rad/s, drawn at +- each.
        title: prefix of the title (the case name).
    """
    swing, stance = _knee_indices(leg_joints)
    names = leg_joints if leg_joints is not None else [f"leg joint {i}" for i in range(12)]
    fig = Figure(figsize=(7.5, 4.2))
    ax = fig.add_subplot()
    ax.plot(
        t, qvel[:, int(leg_dofs[swing])], color="C0", lw=2, label=f"swing knee ({names[swing]})"
    )
    ax.plot(
        t,
        qvel[:, int(leg_dofs[stance])],
        color="C1",
        lw=1.2,
        alpha=0.8,
        label=f"stance knee ({names[stance]})",
    )
    if speed_limit is not None:
        limits = sorted({float(speed_limit[swing]), float(speed_limit[stance])})
        for lim, ls in zip(limits, ("--", ":"), strict=False):  # stance and swing may differ
            ax.axhline(
                lim, color="red", ls=ls, lw=1.2, label=f"speed limit (\u00b1{lim:.2f} rad/s)"
            )
            ax.axhline(-lim, color="red", ls=ls, lw=1.2)
    ax.axhline(0.0, color="black", lw=0.6)
    ax.set_xlim(float(t[0]), float(t[-1]))
    ax.set_xlabel("time (s)")
    ax.set_ylabel("knee joint speed (rad/s)")
    ax.set_title(f"{title}: knee joint speed")
    ax.grid(alpha=0.3)
    ax.legend(fontsize="small", loc="upper center", bbox_to_anchor=(0.5, -0.14), ncols=3)
    return fig


def swing_foot_figure(
    swing_sole: np.ndarray,
    swing_corners: np.ndarray,
    floor_x: np.ndarray,
    floor_z: np.ndarray,
    *,
    stride: float,
    sole: Mapping[str, float],
    title: str = "",
    swing_x: tuple[float, float] | None = None,
) -> Figure:
    """Swing sole height against x with the virtual floor (paper Fig. 5).

    Args:
        swing_sole: (K, 3) world position of the swing sole point, m.
        swing_corners: (K, C, 3) world positions of the swing sole's outline points, m.
        floor_x, floor_z: (F,) the virtual floor's height profile along the swing foot's line, m.
        stride: l, m: the footprints are at x = -l and x = +l.
        sole: ``rear``, ``front`` (and ``half_width``) of the sole rectangle, m.
        title: prefix of the title (the case name).
        swing_x: the footprints' x at t = 0 and t_f where they are not -l and +l (a
            fixed-configuration step), m.
    """
    lowest = swing_corners[np.arange(swing_corners.shape[0]), np.argmin(swing_corners[..., 2], 1)]
    floor_x, floor_z = np.asarray(floor_x, float), np.asarray(floor_z, float)
    fig = Figure(figsize=(8, 4.2))
    ax = fig.add_subplot()
    ax.fill_between(floor_x, 0.0, floor_z, where=floor_z > 0, color="red", alpha=0.08, lw=0)
    ax.plot(floor_x, floor_z, color="red", ls="--", lw=1.5, label="border of the restricted area")
    ax.plot(swing_sole[:, 0], swing_sole[:, 2], color="C0", lw=2, label="swing sole point")
    ax.plot(lowest[:, 0], lowest[:, 2], color="C2", lw=1.2, label="lowest point of the outline")
    rear, front = float(sole["rear"]), float(sole["front"])
    for k, x0 in enumerate((-stride, stride) if swing_x is None else swing_x):
        ax.plot(
            [x0 - rear, x0 + front],
            [0.0, 0.0],
            color="0.3",
            lw=6,
            solid_capstyle="butt",
            label="start and end footprints" if k == 0 else None,
        )
    ax.axhline(0.0, color="black", lw=0.6)
    top = max(float(np.max(swing_sole[:, 2])), float(np.max(floor_z)), float(np.max(lowest[:, 2])))
    bottom = min(0.0, float(np.min(lowest[:, 2])))
    pad = 0.08 * (top - bottom) + 1e-3
    ax.set_ylim(bottom - pad, top + pad)
    ax.set_xlim(float(floor_x.min()), float(floor_x.max()))
    ax.set_xlabel("x, along the walking direction (m)")
    ax.set_ylabel("swing foot height z (m)")
    ax.set_title(f"{title}: swing foot trajectory")
    ax.grid(alpha=0.3)
    ax.legend(fontsize="small", loc="upper center", bbox_to_anchor=(0.5, -0.14), ncols=2)
    return fig


def _step_map(xy: np.ndarray, k: int, stride: float, width: float) -> np.ndarray:
    """Points of the stored left-stance step, (..., 2), mapped into step k of three.

    Step 1 is the mirrored step on the right sole at (stride, -width); step 2 is step 0 moved
    forward by two strides.
    """
    x, y = xy[..., 0], xy[..., 1]
    if k == 1:
        return np.stack([stride + x, -width - y], axis=-1)
    return np.stack([k * stride + x, y], axis=-1)


def com_zmp_figure(
    t: np.ndarray,
    com: np.ndarray,
    zmp: np.ndarray,
    *,
    stride: float,
    width: float,
    sole: Mapping[str, float],
    zmp_margin: float,
    title: str = "",
    swing_x: tuple[float, float] | None = None,
) -> Figure:
    """COM and ZMP over three consecutive steps, with the support rectangles (paper Fig. 6).

    The three steps are the stored left-stance step, its mirror on the right foot, and the
    stored step again, two strides on. A fixed-configuration step (``swing_x`` given: the swing
    sole's x at t = 0 and t_f) is not repeated: it is drawn alone, with the swing sole's start
    and end footprints.

    Args:
        t: (K,) time, s, from 0 to the step time.
        com: (K, 3) centre of mass, world (left sole frame), m.
        zmp: (K, 2) ZMP in the stance sole frame, m.
        stride, width: l and w, m.
        sole: ``rear``, ``front``, ``half_width`` of the sole rectangle, m, and ``polygon``
            ([[x, y], ...], counter-clockwise) where the robot's sole is one.
        zmp_margin: the ZMP region is the sole shrunk by this much on each side, m.
        title: prefix of the title (the case name).
    """
    t = np.asarray(t, float)
    step_time = float(t[-1] - t[0])
    marks = np.arange(t[0], t[-1] + 1e-9, 0.1)
    mark_com = np.stack([np.interp(marks, t, com[:, i]) for i in range(2)], axis=-1)
    mark_zmp = np.stack([np.interp(marks, t, zmp[:, i]) for i in range(2)], axis=-1)
    rear, front, half = float(sole["rear"]), float(sole["front"]), float(sole["half_width"])
    m = float(zmp_margin)
    outline = np.asarray(
        sole.get("polygon") or [[-rear, -half], [front, -half], [front, half], [-rear, half]], float
    )
    outlines = {
        "sole (support polygon)": (outline, "red", "--"),
        f"ZMP constraint (sole less {1000 * m:.0f} mm)": (_shrunk(outline, m), "green", "-"),
    }

    fig = Figure(figsize=(9, 7.5))
    top, bottom = fig.subplots(2, 1, height_ratios=[2.2, 1])
    n_steps = 3 if swing_x is None else 1
    for k, x0 in enumerate(() if swing_x is None else swing_x):
        top.add_patch(
            Polygon(
                outline + np.array([x0, -width]),
                closed=True,
                fill=False,
                ec="0.5",
                ls="--",
                lw=1.0,
                label="swing sole at t = 0 and t_f" if k == 0 else None,
            )
        )
    for k in range(n_steps):
        first = k == 0
        for label, (poly, color, ls) in outlines.items():
            top.add_patch(
                Polygon(
                    _step_map(poly, k, stride, width),
                    closed=True,
                    fill=False,
                    ec=color,
                    ls=ls,
                    lw=1.3,
                    label=label if first else None,
                )
            )
        c, p = _step_map(com[:, :2], k, stride, width), _step_map(zmp, k, stride, width)
        top.plot(c[:, 0], c[:, 1], color="red", ls=":", lw=2, label="COM" if first else None)
        top.plot(p[:, 0], p[:, 1], color="blue", lw=1.5, label="ZMP" if first else None)
        for pts, color in ((mark_com, "red"), (mark_zmp, "blue")):
            q = _step_map(pts, k, stride, width)
            top.plot(
                q[:, 0],
                q[:, 1],
                "x",
                color=color,
                ms=5,
                label="every 100 ms" if first and color == "blue" else None,
            )
        x_mid = _step_map(np.array([0.5 * (front - rear), 0.0]), k, stride, width)[0]
        side = "right" if k == 1 else "left"
        top.text(
            x_mid,
            0.02,
            f"step {k + 1}: {side} stance",
            transform=top.get_xaxis_transform(),
            ha="center",
            va="bottom",
            fontsize="small",
        )
    top.set_aspect("equal", adjustable="datalim")
    top.set_xlabel("x (m)")
    top.set_ylabel("y (m)")
    top.set_title(
        f"{title}: COM and ZMP " + ("over three steps" if n_steps == 3 else "of the step")
    )
    top.grid(alpha=0.3)
    top.legend(fontsize="small", loc="upper center", bbox_to_anchor=(0.5, -0.1), ncols=6)

    for k in range(n_steps):
        bottom.plot(t + k * step_time, com[:, 2], color="red", lw=1.5)
        if k:
            bottom.axvline(k * step_time, color="0.5", ls=":", lw=1)
    bottom.set_xlim(float(t[0]), float(t[0]) + n_steps * step_time)
    bottom.set_xlabel("time (s)")
    bottom.set_ylabel("COM height (m)")
    bottom.set_title("COM height (dotted: support changes)", fontsize="medium")
    bottom.grid(alpha=0.3)
    fig.set_layout_engine("constrained")
    return fig


def _shrunk(polygon: np.ndarray, margin: float) -> np.ndarray:
    """A convex counter-clockwise polygon (V, 2) with every edge moved inwards by `margin`: its
    vertices are where neighbouring moved edges meet (the ZMP constraint's region)."""
    from jaxwalk.robot import halfplanes  # numpy only; robot imports mujoco, not jax

    h = halfplanes(polygon)
    n, b = h[:, :2], h[:, 2] - margin
    prev = np.roll(np.arange(len(polygon)), 1)
    return np.array(
        [np.linalg.solve(np.stack([n[j], n[i]]), [b[j], b[i]]) for i, j in enumerate(prev)]
    )


# --- summary.md ---------------------------------------------------------------------------


def _join(*parts: str | None) -> str | None:
    return ", ".join(p for p in parts if p) or None


def _table(header: Sequence[str], rows: Sequence[Sequence[Any]], align: str = "") -> list[str]:
    """A markdown table without the rows whose value (last cell) is missing."""
    return tables.table(header, rows, align, drop_missing=True)


EQUALITY_GROUPS = (
    "swing_position",
    "swing_orientation",
    "swing_velocity",
    "swing_angular_velocity",
)
"""The constraint groups that are equalities (problem.EQ_GROUPS; the report does not import jax)."""


def _holds(violation: Any, tol: float) -> str:
    if not isinstance(violation, (int, float)):
        return "-"
    return "yes" if violation <= tol else "**no**"


def _rate(k: Any, n: Any) -> str:
    return f"{100.0 * k / n:.1f} %" if isinstance(n, (int, float)) and n else "-"


def _stopped(summary: dict, solutions: Mapping[str, np.ndarray], cfg: dict) -> str | None:
    """How the starts ended: on the solver's own certificate test, on a budget, stalled, or
    failed (`records.stop_counts`, from the solutions where they hold the counters: a run.json
    written before ``n_stalled`` counted stalled starts as on the budget)."""
    keys = ("stopped_on_test", "failed", "evaluations", "outer")
    solver = _get(cfg, "solver", {})
    if all(k in solutions for k in keys) and {"max_evals", "max_outer"} <= set(solver):
        counts = records.stop_counts(solutions, solver)
    else:
        counts = {k: _get(summary, k) for k in ("n_stopped_on_test", "n_stopped_on_budget")}
        counts |= {k: _get(summary, k, 0) for k in ("n_stalled", "n_failed")}
    test, budget = counts["n_stopped_on_test"], counts["n_stopped_on_budget"]
    if test is None or budget is None:
        return None
    stalled = counts["n_stalled"]
    return (
        f"{test} on the solver's test, {budget} on the budget"
        + (f", {stalled} stalled (no step left)" if stalled else "")
        + f", {counts['n_failed']} failed"
    )


def _certificate(summary: dict, cfg: dict) -> str | None:
    """The best start's KKT measures (certify.py: scaled stationarity and complementarity)."""
    c = _get(summary, "certificate_of_best")
    if not c:
        return None
    tols = _join(
        _fmt(_get(cfg, "solver.stat_tol"), "tolerances {:.0e}"),
        _fmt(_get(cfg, "solver.comp_tol"), "{:.0e}"),
    )
    return (
        f"stationarity {c['stationarity']:.1e}, complementarity {c['complementarity']:.1e} "
        f"({tols + ', ' if tols else ''}scaled by s_d = {c['s_d']:.3g}, s_c = {c['s_c']:.3g})"
    )


def _convergence(
    summary: Mapping[str, Any], solutions: Mapping[str, np.ndarray], ok: np.ndarray
) -> dict[str, dict[str, Any]]:
    """Per-strategy counts: run.json's ``summary.convergence``, else from ``init`` (S,)."""
    convergence = _get(summary, "convergence")
    if convergence is not None or "init" not in solutions:
        return convergence or {}
    init = np.asarray(solutions["init"]).astype(str)
    cost = np.asarray(solutions["cost"], dtype=float)
    out = {}
    for s in dict.fromkeys(init.tolist()):
        mine = ok & (init == s)
        out[s] = {
            "n_starts": int(np.sum(init == s)),
            "n_converged": int(mine.sum()),
            "best_cost": float(cost[mine].min()) if mine.any() else None,
        }
    return out


def summary_markdown(run: Mapping[str, Any], solutions: Mapping[str, np.ndarray]) -> str:
    """The case's ``summary.md``: a table a person reads first, then the details.

    Args:
        run: run.json's content.
        solutions: solutions.npz's arrays (``cost``, ``converged``; ``max_violation`` and
            ``init`` are used where present).

    Fields missing from run.json are left out.
    """
    cost = np.asarray(solutions["cost"], dtype=float)
    ok = np.asarray(solutions["converged"], dtype=bool) & np.isfinite(cost)
    summary = run.get("summary", {})
    lines = _overview_section(run, solutions, cost, ok)
    lines += _cost_sections(summary, solutions, cost, ok)
    lines += _margins_section(summary, run.get("config", {}))
    lines += _verification_section(summary)
    lines += _timing_section(run.get("timing", {}))
    versions = _get(summary, "versions")
    if versions:
        lines += ["## Versions", ""] + _table(("package", "version"), list(versions.items()))

    lines += ["## Figures", ""] + [f"![{f[:-4]}]({f})" for f in FIGURES] + [""]
    return "\n".join(lines)


def _overview_section(run, solutions, cost: np.ndarray, ok: np.ndarray) -> list[str]:
    """The title and the table a person reads first."""
    cfg, robot, summary = run.get("config", {}), run.get("robot", {}), run.get("summary", {})
    name = _get(cfg, "name", "case")
    n_starts, n_conv = cost.size, int(ok.sum())

    stride, width, step_time = (_get(cfg, k) for k in ("stride", "width", "step_time"))
    mass = _get(robot, "mass")
    best_cost = _get(summary, "best_cost", float(cost[ok].min()) if n_conv else None)
    best_index = _get(summary, "best_index")
    cot = _get(summary, "cost_of_transport")
    if cot is None and None not in (best_cost, mass, stride) and mass * stride > 0:
        cot = best_cost / (mass * GRAVITY * stride)
    power = best_cost / step_time if best_cost is not None and step_time else None
    baseline = _get(summary, "baseline_cost")
    viol = solutions.get("max_violation")
    best_viol = None
    if viol is not None and isinstance(best_index, int) and 0 <= best_index < len(viol):
        best_viol = float(viol[best_index])

    robot_cell = _join(
        _get(cfg, "robot"), _get(robot, "mjcf") and f"`{robot['mjcf']}`", _fmt(mass, "{:.1f} kg")
    )
    periodic = _get(cfg, "periodic")
    advance, cot_unit = stride, "E / (m g stride)"
    if periodic is False:  # a fixed step: the swing sole from its start to its end footprint
        x0, x1 = CaseConfig.from_dict(cfg).swing_x()
        advance, cot_unit = (x1 - x0) / 2, "E / (m g d), d = half the swing sole's travel"
    gait = _join(
        _fmt(stride, "stride {:.3f} m") if periodic is not False else None,
        periodic is False and f"swing sole from x = {x0:.3f} m to {x1:.3f} m",
        _fmt(width, "width {:.3f} m"),
        _fmt(step_time, "step time {:.3f} s"),
        _fmt(
            advance / step_time if advance is not None and step_time else None,
            "speed {:.3f} m/s" if periodic is not False else "mean speed {:.3f} m/s",
        ),
    )
    params = _join(
        _fmt(_get(cfg, "n_ctrl"), "{:d} control points per joint"),
        _fmt(_get(cfg, "n_via"), "{:d} via points"),
        _get(cfg, "init") and f"init {cfg['init']}",
        None if periodic is None else ("periodic" if periodic else "fixed ends"),
        _fmt(_get(cfg, "seed"), "seed {:d}"),
    )
    best_cell = "no converged start"
    if _fmt(best_cost):
        best_cell = f"**{best_cost:.2f} J/step**"
        best_cell += f" (start {best_index})" if best_index is not None else ""
    baseline_cell = _fmt(baseline, "{:.2f} J/step")
    if baseline_cell and best_cost is not None and baseline > 0:
        baseline_cell += f"; the best gait costs {100.0 * best_cost / baseline:.0f} % of it"

    lines = [f"# {name}: energy-optimal walking gait", ""]
    lines += _table(
        ("item", "value"),
        [
            ("case", f"`{name}`"),
            ("robot", robot_cell),
            ("gait", gait),
            ("best cost", best_cell),
            ("cost of transport", _fmt(cot, "{:.4f} (" + cot_unit + ", dimensionless)")),
            ("mean power", _fmt(power, "{:.1f} W (best cost / step time)")),
            (
                "converged (certified local minima)",
                f"{n_conv} / {n_starts} ({_rate(n_conv, n_starts)})",
            ),
            ("how the starts stopped", _stopped(summary, solutions, cfg)),
            ("KKT certificate of the reported start", _certificate(summary, cfg)),
            ("capture-point controller", baseline_cell),
            ("largest constraint violation of the best", _fmt(best_viol, "{:.2e}")),
            ("parameterisation", params),
        ],
    )

    return lines


def _cost_sections(summary, solutions, cost: np.ndarray, ok: np.ndarray) -> list[str]:
    """Convergence by initial guess and the converged costs' quartiles."""
    lines, n_conv = [], int(ok.sum())
    convergence = _convergence(summary, solutions, ok)
    if convergence:
        lines += ["## Convergence by initial guess", ""]
        lines += _table(
            ("strategy", "starts", "converged", "rate", "best cost (J/step)"),
            [
                (
                    s,
                    c.get("n_starts"),
                    c.get("n_converged"),
                    _rate(c.get("n_converged", 0), c.get("n_starts")),
                    _fmt(c.get("best_cost"), "{:.2f}") or "-",
                )
                for s, c in convergence.items()
            ],
            "lrrrr",
        )

    if n_conv:
        lines += ["## Converged costs (J/step)", ""]
        quartiles = np.percentile(cost[ok], [0, 25, 50, 75, 100])
        lines += _table(
            ("converged", "min", "25 %", "median", "75 %", "max"),
            [(n_conv, *(f"{v:.2f}" for v in quartiles))],
            "rrrrrr",
        )

    return lines


def _margins_section(summary, cfg) -> list[str]:
    """Each constraint group's violation and margin at the best solution."""
    lines = []
    margins = _get(summary, "constraint_margins")
    tol = _get(cfg, "solver.tol", 1e-3)
    if margins:
        lines += [
            "## Constraint margins of the best solution",
            "",
            (
                "max violation: the largest violation (0 where the group holds exactly); within"
                f" tolerance: max violation <= {tol:g} in the group's unit (the certificate's"
                " rule); min margin: the smallest distance to a bound of an inequality group"
                " (negative where violated); an equality group has no margin."
            ),
            "",
        ]
        lines += _table(
            ("group", "max violation", "within tolerance", "min margin", "between via points",
             "unit"),
            [
                (
                    g,
                    _fmt(m.get("max_violation"), "{:.3g}"),
                    _holds(m.get("max_violation"), tol),
                    "equality" if g in EQUALITY_GROUPS else _fmt(m.get("min_margin"), "{:.3g}"),
                    _fmt(m.get("between_via_points"), "{:.3g}") or "-",
                    m.get("unit", ""),
                )
                for g, m in margins.items()
            ],
            "lrlrrl",
        )  # fmt: skip
        lines += [
            "'between via points': the largest violation on the dense grid of the exact cost "
            "(the constraints are enforced at the via points only, eq. 16).",
            "",
        ]

    return lines


def _verification_section(summary) -> list[str]:
    """The MuJoCo C re-check of best.npz (`jaxwalk verify`), where it ran."""
    lines = []
    check = _get(summary, "verification")
    if check:
        lines += ["## Re-check with MuJoCo C (mj_inverse, mj_jac) from best.npz alone", ""]
        lines += _table(
            ("check", "value"),
            [
                ("samples", check.get("samples")),
                (
                    "qfrc_inverse + [0; joint friction] = [0; tau] + J^T W, max relative error",
                    _fmt(check.get("consistency_rule_max_rel"), "{:.1e}"),
                ),
                (
                    "stance site offset from the origin",
                    _fmt(check.get("stance_site_max_offset_m"), "{:.1e} m"),
                ),
                (
                    "stance site velocity, largest component",
                    _fmt(check.get("stance_site_max_velocity"), "{:.1e} m/s or rad/s"),
                ),
                (
                    "cost from mj_inverse torques",
                    _fmt(check.get("cost_from_mj_inverse"), "{:.4f} J"),
                ),
                ("cost saved", _fmt(check.get("cost_saved"), "{:.4f} J")),
                ("relative difference", _fmt(check.get("cost_rel_diff"), "{:.1e}")),
            ],
        )
        limits = check.get("c_violations")
        if limits:
            lines += [
                "Limits recomputed from the MuJoCo C torques, wrench and site positions on every "
                "sample of best.npz (largest violation, 0 where it holds):",
                "",
            ]
            units = {
                "joint_angle": "rad",
                "joint_speed": "rad/s",
                "joint_torque": "N m",
                "friction": "N",
                "zmp": "m",
                "self_collision": "m",
            }
            lines += _table(
                ("group", "max violation", "unit"),
                [(g, _fmt(v, "{:.3g}"), units.get(g, "")) for g, v in limits.items()],
                "lrl",
            )

    return lines


def _timing_section(timing) -> list[str]:
    """Wall, compile and solve time, iterations and evaluations."""
    lines = []
    iterations = _get(timing, "iterations", {})
    timing_rows = [
        ("wall", _fmt(_get(timing, "wall_s"), "{:.1f} s")),
        ("compile", _fmt(_get(timing, "compile_s"), "{:.1f} s")),
        ("solve", _fmt(_get(timing, "solve_s"), "{:.1f} s")),
        ("per start", _fmt(_get(timing, "per_start_s"), "{:.2f} s (the paper: ~1800 s)")),
        ("per converged start", _fmt(_get(timing, "per_converged_s"), "{:.2f} s")),
        ("outer iterations (all starts)", _get(iterations, "outer")),
        ("inner iterations (all starts)", _get(iterations, "inner")),
        ("evaluations (all starts)", _get(iterations, "evaluations")),
        ("evaluations of the longest start", _get(iterations, "evaluations_max")),
        ("device", _get(timing, "device")),
        ("dtype", _get(timing, "dtype")),
    ]
    if any(v is not None for _, v in timing_rows):
        lines += ["## Timing", ""] + _table(("item", "value"), timing_rows)

    return lines


# --- entry points -------------------------------------------------------------------------


def report_case(case_dir: str | os.PathLike[str]) -> list[Path]:
    """Rewrite the figures and summary.md of one case folder from its saved files.

    Args:
        case_dir: a folder holding run.json, solutions.npz and best.npz.

    Returns:
        The files written: ``FIGURES`` then ``summary.md``, in ``case_dir``.

    Raises:
        FileNotFoundError: a file is missing (named); ReportError: a needed field is missing.
    """
    case = records.read_case(case_dir)
    _check_fields(case)
    run, sol, best, folder = case["run"], case["solutions"], case["best"], case["dir"]
    cfg, robot = run["config"], run["robot"]
    title = _get(cfg, "name", folder.name)
    speed_limit = _get(robot, "speed_limit")
    if speed_limit is not None:  # the optimisation's limit: the model's times speed_scale
        speed_limit = np.asarray(speed_limit, float) * _get(cfg, "constraints.speed_scale", 1.0)

    swing_x = None  # a periodic step's footprints are at -stride and +stride
    if not cfg.get("periodic", True):
        swing_x = CaseConfig.from_dict(cfg, source=str(folder / "run.json")).swing_x()

    def figures():  # one at a time: each is saved and dropped before the next is drawn
        yield histogram_figure(
            sol["cost"],
            sol["converged"],
            init=sol.get("init"),
            baseline_cost=_baseline_cost(folder, run),
            title=title,
        )
        yield knee_speed_figure(
            best["t"],
            best["qvel"],
            best["leg_dofs"],
            leg_joints=_get(robot, "leg_joints"),
            speed_limit=speed_limit,
            title=title,
        )
        yield swing_foot_figure(
            best["swing_sole"],
            best["swing_corners"],
            best["floor_x"],
            best["floor_z"],
            stride=cfg["stride"],
            sole=robot["sole"],
            title=title,
            swing_x=swing_x,
        )
        yield com_zmp_figure(
            best["t"],
            best["com"],
            best["zmp"],
            stride=cfg["stride"],
            width=cfg["width"],
            sole=robot["sole"],
            zmp_margin=cfg["constraints"]["zmp_margin"],
            title=title,
            swing_x=swing_x,
        )

    written = [
        io.save_figure(fig, folder / name, dpi=DPI)
        for name, fig in zip(FIGURES, figures(), strict=True)
    ]
    siblings = _sibling_convergence(folder, cfg)
    if siblings and _get(run, "summary.convergence"):
        summary = dict(run["summary"])
        summary["convergence"] = {**summary["convergence"], **siblings}
        run = {**run, "summary": summary}
    text = summary_markdown(run, sol)
    if (folder / "sim.json").is_file() or (folder / "baseline.json").is_file():
        written += _simulation_figures(folder)
        text += "\n" + simulation_markdown(folder)
    written.append(io.write_text(folder / "summary.md", text))
    return written


# --- closed-loop execution (jaxwalk simulate / baseline) ---------------------------------------

SIM_FIGURES = ("sim_cost.png", "sim_tracking.png")


def _baseline_cost(folder: Path, run: Mapping[str, Any]) -> float | None:
    """The capture-point baseline's executed cost per step (baseline.json), if there is one."""
    if (folder / "baseline.json").is_file():
        return records.read_baseline(folder)["cost_per_step_mean"]
    return _get(run, "summary.baseline_cost")


def _trial_costs(doc: Mapping[str, Any]) -> np.ndarray:
    return np.array(
        [c for row in doc.get("trials", []) for c in row.get("executed_cost_per_step", [])], float
    )


def sim_cost_figure(sim: Mapping[str, Any] | None, baseline: Mapping[str, Any] | None) -> Figure:
    """Executed energy per step against the planned cost (paper Fig. 7 bottom).

    Histograms of every simulated step of the perturbed trials, the nominal execution's steps
    as ticks, the planned cost dashed red; the capture-point baseline likewise in green.
    """
    fig = Figure(figsize=(7.5, 4.5))
    ax = fig.add_subplot()
    for doc, color, name in ((sim, "C0", "optimal gait"), (baseline, "C2", "capture point")):
        if doc is None:
            continue
        costs = _trial_costs(doc)
        if costs.size:
            n_trials = len(doc.get("trials", []))
            ax.hist(
                costs,
                bins=20,
                color=color,
                alpha=0.6,
                edgecolor="white",
                label=f"{name}: executed, {n_trials} perturbed trials ({costs.size} steps)",
            )
        nominal = np.asarray(doc.get("executed_cost_per_step", []), float)
        if nominal.size:
            ax.plot(
                nominal,
                np.zeros_like(nominal),
                "|",
                color=color,
                ms=18,
                mew=2,
                label=f"{name}: executed, nominal model (mean {nominal.mean():.2f} J)",
            )
        planned = doc.get("planned_cost")
        if planned is not None:
            ax.axvline(
                planned,
                color="red" if doc is sim else "darkgreen",
                ls="--",
                lw=1.6,
                label=f"{name}: planned {planned:.2f} J",
            )
    ax.set_xlabel("energy per step (J), eq. 5 on simulated joint torques and speeds")
    ax.set_ylabel("number of steps")
    ax.set_title("closed-loop execution in MuJoCo: executed against planned cost")
    ax.grid(alpha=0.3)
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize="x-small", loc="best")
    return fig


def sim_tracking_figure(
    arrays: Mapping[str, np.ndarray], *, stride: float, step_time: float, title: str = ""
) -> Figure:
    """ZMP and COM, measured against reference, over the nominal execution (x, y, top view)."""
    t = np.asarray(arrays["time"])
    fig = Figure(figsize=(11, 6.5))
    gs = fig.add_gridspec(2, 2, width_ratios=(1.6, 1))
    # x less the mean walking speed, so that the tracking errors are visible
    drift = np.zeros((t.size, 2))
    drift[:, 0] = stride * t / step_time
    for row, (axis, name) in enumerate(((0, "x - stride t / step time"), (1, "y"))):
        ax = fig.add_subplot(gs[row, 0])
        sub = drift[:, axis]
        ax.plot(
            t, arrays["zmp"][:, axis] - sub, color="C0", lw=0.7, alpha=0.8, label="ZMP measured"
        )
        ax.plot(
            t, arrays["zmp_ref"][:, axis] - sub, color="C0", ls="--", lw=1.2, label="ZMP desired"
        )
        ax.plot(t, arrays["com"][:, axis] - sub, color="C3", lw=1.4, label="COM")
        ax.plot(t, arrays["com_ref"][:, axis] - sub, color="k", ls=":", lw=1.2, label="COM planned")
        ax.plot(
            t,
            arrays["com_cmd"][:, axis] - sub,
            color="C1",
            lw=0.9,
            alpha=0.8,
            label="COM commanded (eq. 20)",
        )
        for k in np.arange(step_time, t[-1] if t.size else 0.0, step_time):
            ax.axvline(k, color="grey", lw=0.4)
        ax.set_ylabel(f"{name} (m)")
        ax.grid(alpha=0.3)
        if row == 0:
            ax.legend(fontsize="x-small", ncol=3, loc="upper left")
        else:
            ax.set_xlabel("time (s); grey: support changes")
    ax = fig.add_subplot(gs[:, 1])
    ax.plot(arrays["zmp"][:, 0], arrays["zmp"][:, 1], color="C0", lw=0.5, alpha=0.7, label="ZMP")
    ax.plot(arrays["com"][:, 0], arrays["com"][:, 1], color="C3", lw=1.4, label="COM")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title("top view")
    ax.grid(alpha=0.3)
    ax.legend(fontsize="x-small")
    fig.suptitle(f"{title}: balance controller tracking, nominal model")
    fig.tight_layout()
    return fig


def weight_shift_figure(
    before: Mapping[str, np.ndarray], after: Mapping[str, np.ndarray], *, width: float
) -> Figure:
    """The planned double support of a walk (`jaxwalk walk`'s weight_shift_*.npz): the normal
    force on each sole, and the lateral COM and centre of pressure between the soles."""
    fig = Figure(figsize=(10, 5.5))
    axes = fig.subplots(2, 2, sharex="col")
    for col, (name, a) in enumerate(
        (("before the start step", before), ("after the stop step", after))
    ):
        t, wrench = np.asarray(a["t"]), np.asarray(a["wrench"])
        ax = axes[0, col]
        ax.plot(t, wrench[:, 0, 2], color="C0", lw=1.4, label="left sole")
        ax.plot(t, wrench[:, 1, 2], color="C1", lw=1.4, label="right sole")
        ax.plot(t, wrench[:, :, 2].sum(1), color="k", ls=":", lw=1.0, label="both")
        ax.set_ylabel("normal force (N)")
        ax.set_title(f"{name}: {float(a['cost']):.2f} J planned")
        ax.grid(alpha=0.3)
        ax.legend(fontsize="x-small")
        ax = axes[1, col]
        ax.plot(t, np.asarray(a["com"])[:, 1], color="C3", lw=1.4, label="COM y")
        ax.plot(t, np.asarray(a["zmp"])[:, 1], color="C0", ls="--", lw=1.2, label="CoP y (both)")
        for y, side in ((0.0, "left"), (-width, "right")):
            ax.axhline(y, color="grey", lw=0.6)
            ax.annotate(f"{side} sole", (t[0], y), fontsize="x-small", color="grey")
        ax.set_xlabel("time in the phase (s)")
        ax.set_ylabel("y (m)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize="x-small", loc="center right")
    fig.suptitle("planned double support: the weight moves between the feet")
    fig.tight_layout()
    return fig


def _simulation_figures(folder: Path) -> list[Path]:
    sim = records.read_sim(folder) if (folder / "sim.json").is_file() else None
    base = records.read_baseline(folder) if (folder / "baseline.json").is_file() else None
    written = [io.save_figure(sim_cost_figure(sim, base), folder / SIM_FIGURES[0], dpi=DPI)]
    if sim is not None and (folder / "sim.npz").is_file():
        fig = sim_tracking_figure(
            io.read_npz(folder / "sim.npz"),
            stride=sim["stride"],
            step_time=sim["step_time"],
            title=str(sim.get("case", folder.name)),
        )
        written.append(io.save_figure(fig, folder / SIM_FIGURES[1], dpi=DPI))
    return written


def simulation_markdown(folder: Path) -> str:
    """The closed-loop section of summary.md: planned against executed, and the baseline."""
    sim = records.read_sim(folder) if (folder / "sim.json").is_file() else None
    base = records.read_baseline(folder) if (folder / "baseline.json").is_file() else None
    lines = ["## Closed-loop execution in MuJoCo", ""]
    rows = []
    for doc, name in ((sim, "optimal gait"), (base, "capture-point baseline")):
        if doc is None:
            continue
        ts = doc.get("trials_summary", {})
        rows.append(
            [
                name,
                _fmt(doc.get("planned_cost"), "{:.2f}"),
                f"{doc.get('steps_completed')}/{_get(doc, 'settings.steps')}"
                + (f" (fell at {doc['fell_time']:.2f} s)" if doc.get("fell") else ""),
                _fmt(doc.get("executed_cost_mean"), "{:.2f}"),
                _fmt(100 * doc["relative_cost_error"], "{:+.1f}%")
                if doc.get("relative_cost_error") is not None
                else None,
                f"{ts.get('n_walked_all_steps')}/{ts.get('n')}",
                _fmt(ts.get("cost_per_step_median"), "{:.2f}"),
                _fmt(_get(doc, "zmp_tracking_error.rms"), "{:.4f}"),
                _fmt(doc.get("advance_per_step"), "{:.3f}") or "-",
            ]
        )
    lines += _table(
        [
            "gait",
            "planned J/step",
            "steps walked (nominal)",
            "executed J/step (nominal)",
            "executed vs planned",
            "perturbed trials that walked every step",
            "executed J/step (trials, median)",
            "ZMP error rms (m)",
            "advance per step (m)",
        ],
        rows,
    )
    if sim and base and sim.get("executed_cost_mean") and base.get("executed_cost_mean"):
        ratio = sim["executed_cost_mean"] / base["executed_cost_mean"]
        lines += [
            "",
            f"Optimal / capture-point executed energy per step: **{ratio:.2f}** "
            f"({100 * (1 - ratio):.0f}% less). The paper: about a third in simulation, "
            "55% less on the real robot.",
        ]
        sp = _get(base, "pattern.speed_limit_use_max")
        if sp is not None:
            lines.append(
                f"The baseline's joint speeds reach {100 * sp:.0f}% of the limits "
                "(the optimum respects them)."
            )
    lines += [
        "",
        "Figures: `sim_cost.png` (Fig. 7 bottom), `sim_tracking.png`, `filmstrip.png` (Fig. 1).",
    ]
    return "\n".join(lines) + "\n"


def report_simulation(folder: str | os.PathLike[str]) -> list[Path]:
    """Rebuild the simulation figures (and summary.md when the folder is a case folder)."""
    folder = Path(folder)
    if (folder / "run.json").is_file():
        return report_case(folder)
    return _simulation_figures(folder)


SAME_GAIT = ("robot", "stride", "width", "step_time", "n_ctrl", "n_via")


def _sibling_convergence(folder: Path, cfg: Mapping[str, Any]) -> dict[str, dict[str, Any]]:
    """Convergence of the same gait from other initial guesses, read from sibling case folders."""
    out = {}
    for other in sorted(folder.parent.iterdir()):
        if other == folder or not (other / "run.json").is_file():
            continue
        o = records.read_run(other)
        c = o["config"]
        if all(c.get(k) == cfg.get(k) for k in SAME_GAIT) and c.get("init") != cfg.get("init"):
            for s, v in (_get(o, "summary.convergence") or {}).items():
                out[f"{s} (case {other.name})"] = v
    return out


def report_dir(out_dir: str | os.PathLike[str]) -> list[Path]:
    """Rewrite the report of every case folder (a subfolder with run.json) under ``out_dir``.

    ``out_dir`` may itself be a case folder. Folders without run.json (cases an interrupted
    sweep has not finished) are skipped.

    Returns:
        Every file written, case by case.

    Raises:
        FileNotFoundError: ``out_dir`` is missing, holds no case folder, or a case folder lacks
            a file (named); ReportError: a needed field is missing (named).
    """
    out_dir = Path(out_dir)
    if out_dir.is_file():
        raise io.InputError(f"{out_dir}: is a file; give a case folder or a sweep folder")
    if not out_dir.is_dir():
        raise io.MissingInput(f"{out_dir}: no such folder")
    if (out_dir / "run.json").is_file():
        cases = [out_dir]
    else:
        cases = sorted(p for p in out_dir.iterdir() if (p / "run.json").is_file())
    if not cases:
        raise io.MissingInput(f"{out_dir}: no case folders (no */run.json)")
    written = [path for case_dir in cases for path in report_case(case_dir)]
    if len(cases) > 1 or cases[0] != out_dir:
        written.append(io.write_text(out_dir / "summary.md", sweep_markdown(cases)))
    if (out_dir / "sweep.json").is_file():  # a study's own files (np_study, library)
        from jaxwalk.studies import write_study

        written += write_study(out_dir)
    return written


def sweep_markdown(cases: Sequence[Path]) -> str:
    """One table over the cases of a sweep folder (e.g. the same gait with each init strategy)."""
    rows = []
    for case_dir in cases:
        run = records.read_run(case_dir)
        c, sm, tm = run["config"], run["summary"], run["timing"]
        n = c.get("n_starts")
        rows.append(
            [
                f"[{case_dir.name}]({case_dir.name}/summary.md)",
                c.get("init"),
                _fmt(c.get("stride"), "{:.3f}"),
                _fmt(c.get("step_time"), "{:.2f}"),
                c.get("n_ctrl"),
                n,
                sm.get("n_converged"),
                _rate(sm.get("n_converged"), n),
                _fmt(sm.get("best_cost"), "{:.2f}") or "-",
                _fmt(sm.get("cost_of_transport"), "{:.3f}") or "-",
                _fmt(tm.get("wall_s"), "{:.0f}"),
            ]
        )
    header = [
        "case",
        "init",
        "stride (m)",
        "step (s)",
        "Np",
        "starts",
        "converged",
        "rate",
        "best (J/step)",
        "CoT",
        "wall (s)",
    ]
    lines = ["# Sweep summary", ""] + _table(header, rows, "llrrrrrrrrr") + [""]
    return "\n".join(lines)
