"""Files of a sweep-level study, rebuilt from the sweep folder's saved files alone.

A sweep file with a ``[study] kind`` makes ``jaxwalk sweep`` record the kind in
``OUT/sweep.json`` (``{"config_path", "study", "cases"}``) and call ``write_study(OUT)`` when
every case is done. The studies:

* ``np_study`` (paper Fig. 8): the best cost of each execution (one global search per number of
  control points per joint Np and seed) normalised to the lowest cost found, against Np, with a
  fit ``c(Np) / c_min = a + b * exp(-Np / tau)``: ``np_study.json``, ``np_study.png``,
  ``np_study.md``.
* ``library``: a gait library over stride x step time: ``library.csv`` (one row per grid
  point), ``library.json`` (the grid as 2-D arrays), ``library.png`` (heat maps of the best
  cost and the cost of transport), ``library.md``; and, where a sibling folder
  ``<OUT>_cold`` holds cold reference cases of the same names, ``warm_vs_cold.json``.

Only complete case folders (``records.case_complete``) are used; the others are named in the study's
files as missing, so a study of an interrupted sweep says what it lacks. Like ``report``, this
module never imports jax or the solver: figures are ``matplotlib.figure.Figure`` objects drawn
with the Agg renderer, and every file is written with the atomic writers of ``jaxwalk.io``.
"""

from __future__ import annotations

import csv
import io as _stdio
import math
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.colors import Normalize
from matplotlib.figure import Figure
from matplotlib.patches import Patch, Rectangle

from jaxwalk import io, records
from jaxwalk.tables import fmt as _fmt
from jaxwalk.tables import get as _get
from jaxwalk.tables import table as _md_table

__all__ = [
    "FIT_FORMULA",
    "LIBRARY_COLUMNS",
    "fit_exponential",
    "library",
    "library_markdown",
    "markdown",
    "np_study",
    "np_study_markdown",
    "read_sweep",
    "warm_vs_cold",
    "write_study",
]

DPI = 120
PathLike = str | os.PathLike[str]

FIT_FORMULA = "c(Np) / c_min = a + b * exp(-Np / tau)"
"""The model fitted to the normalised best costs of the Np study."""

LIBRARY_COLUMNS = (
    "stride",
    "step_time",
    "width",
    "n_ctrl",
    "best_cost",
    "cost_of_transport",
    "converged",
    "n_converged",
    "wall_s",
    "case",
    "n_starts",
    "warm_source",
    "n_warm",
    "best_from",
    "sim_steps",
    "sim_fell",
    "sim_cost_per_step",
)
"""Columns of ``library.csv``, in order. The ``sim_`` columns (steps walked, whether it fell,
executed J per step on the nominal model) are filled where ``jaxwalk simulate`` has run on the
case folder, empty elsewhere."""

GRID_TOL = 1e-9  # stride and step-time values closer than this are the same grid value
WITHIN = 0.01  # warm_vs_cold: "as good as cold" means within 1 % of the cold cost, or better


# --- reading a sweep folder ---------------------------------------------------------------


def _num(x: Any) -> float | None:
    """A finite float, or None (missing, null, NaN, not a number)."""
    if x is None or isinstance(x, bool) or not isinstance(x, (int, float, np.number)):
        return None
    x = float(x)
    return x if math.isfinite(x) else None


def read_sweep(out_dir: PathLike) -> dict[str, Any]:
    """Read and check ``out_dir/sweep.json``.

    Returns:
        ``{"config_path": str | None, "study": str | None, "cases": [str, ...], "wall_s":
        float | None}`` (``wall_s``: the sweep's own wall time, None in a file written before
        the sweep ended or by an older jaxwalk).

    Raises:
        FileNotFoundError: ``out_dir`` or its sweep.json is missing (named).
        ValueError: sweep.json does not parse, or a key is missing or of the wrong type (the
            message names the file and the key).
    """
    out_dir = Path(out_dir)
    if not out_dir.is_dir():
        raise io.MissingInput(f"{out_dir}: no such sweep folder")
    path = out_dir / "sweep.json"
    if not path.is_file():
        raise io.MissingInput(
            f"{path}: missing (a sweep folder written by `jaxwalk sweep` holds sweep.json)"
        )
    sweep = records.read_sweep(out_dir)
    cases = sweep["cases"]
    if not all(cases):
        raise io.InputError(f"{path}: key 'cases' holds an empty case name")
    study = sweep.get("study")
    if study is not None and study not in _WRITERS:
        raise io.InputError(
            f"{path}: key 'study' must be one of {', '.join(_WRITERS)} or null, got {study!r}"
        )
    return {
        "config_path": sweep.get("config_path"),
        "study": study,
        "cases": list(cases),
        "wall_s": _num(sweep.get("wall_s")),
    }


def _wall_sentence(summary: Mapping[str, Any]) -> str:
    """The sweep's wall time, where sweep.json has it: its cases share pools side by side, so
    the sum of their own wall times (each from its first start to its last) is not it."""
    cases = f"{summary['wall_s_total']:.0f} s"
    if summary.get("sweep_wall_s") is None:
        return f"The cases' wall times add up to {cases} (the sweep's own is not recorded)."
    return (
        f"Sweep wall time {summary['sweep_wall_s']:.0f} s (its cases' own wall times, which"
        f" overlap in a pool, add up to {cases})."
    )


def _complete_runs(out_dir: Path, cases: Sequence[str]) -> tuple[list[dict], list[str]]:
    """(run.json of every complete case, in sweep order; names of the incomplete ones)."""
    runs, missing = [], []
    for name in cases:
        folder = out_dir / name
        if records.case_complete(folder):
            run = records.read_run(folder)
            runs.append({"case": name, "dir": folder, **run})
        else:
            missing.append(name)
    return runs, missing


def _need(run: Mapping[str, Any], dotted: str) -> Any:
    """A field every study needs; ValueError naming the file and key where it is missing."""
    value = _get(run, dotted)
    if value is None:
        raise io.InputError(f"{run['dir'] / 'run.json'}: lacks key '{dotted}'")
    return value


def _best_cost(run: Mapping[str, Any]) -> float | None:
    """The case's best converged cost, J; None where no start converged."""
    if not _get(run, "summary.n_converged"):
        return None
    return _num(_get(run, "summary.best_cost"))


def _gait_title(run: Mapping[str, Any] | None) -> str:
    if run is None:
        return "no complete case"
    cfg = run.get("config", {})
    parts = [
        cfg.get("robot"),
        _fmt(_get(cfg, "stride"), "stride {:.3g} m"),
        _fmt(_get(cfg, "width"), "width {:.3g} m"),
        _fmt(_get(cfg, "step_time"), "step {:.3g} s"),
    ]
    return ", ".join(p for p in parts if p)


# --- the Np study -------------------------------------------------------------------------


def fit_exponential(
    x: Sequence[float] | np.ndarray,
    y: Sequence[float] | np.ndarray,
    *,
    tau_range: tuple[float, float] | None = None,
    n_grid: int = 2001,
) -> dict[str, Any]:
    """Least-squares fit of ``y = a + b * exp(-x / tau)``, numpy only.

    For fixed ``tau`` the model is linear in ``(a, b)``, solved exactly by linear least squares;
    ``tau`` is scanned on a log grid of ``n_grid`` values, and the best grid value is refined by
    a golden-section search between its neighbours (on exact data this recovers ``tau`` to
    ~1e-8 instead of the grid's spacing).

    Args:
        x: (N,) abscissae, e.g. control points per joint Np.
        y: (N,) values, e.g. best cost / lowest cost (dimensionless).
        tau_range: (lo, hi) of the scan, in units of x; default from 0.05 x the smallest
            spacing of the distinct x to 100 x their span.
        n_grid: number of log-spaced ``tau`` values scanned.

    Returns:
        ``{"formula", "a", "b", "tau", "rmse", "fitted_on", "tau_at_bound"}``: ``rmse`` is the
        root mean square residual (units of y), ``fitted_on`` the number of points, and
        ``tau_at_bound`` true where the best ``tau`` is an end of the scan (the data do not pin
        ``tau`` down, e.g. flat or straight data). ``a``, ``b``, ``tau``, ``rmse`` are None,
        with a ``note``, where there are fewer than 3 distinct x (the fit is then not
        determined: with 2 distinct x every tau fits exactly).
    """
    x = np.asarray(x, dtype=float).ravel()
    y = np.asarray(y, dtype=float).ravel()
    if x.shape != y.shape:
        raise ValueError(f"fit_exponential: x {x.shape} and y {y.shape} differ in shape")
    keep = np.isfinite(x) & np.isfinite(y)
    x, y = x[keep], y[keep]
    out: dict[str, Any] = {
        "formula": FIT_FORMULA,
        "a": None,
        "b": None,
        "tau": None,
        "rmse": None,
        "fitted_on": int(x.size),
        "tau_at_bound": None,
    }
    distinct = np.unique(x)
    if distinct.size < 3:  # 3 parameters: with 2 distinct x any tau fits them exactly
        out["note"] = f"too few distinct Np to fit 3 parameters: {distinct.size} (needs 3)"
        return out
    if tau_range is None:
        span = float(distinct[-1] - distinct[0])
        tau_range = (0.05 * float(np.min(np.diff(distinct))), 100.0 * span)
    lo, hi = np.log(tau_range[0]), np.log(tau_range[1])
    x0 = float(distinct[0])  # exp(-(x - x0) / tau): keeps the basis O(1), b rescaled at the end

    def solve(log_tau: float) -> tuple[float, float, float]:
        basis = np.exp(-(x - x0) / np.exp(log_tau))
        design = np.stack([np.ones_like(x), basis], axis=1)
        (a, b), *_ = np.linalg.lstsq(design, y, rcond=None)
        sse = float(np.sum((design @ np.array([a, b]) - y) ** 2))
        return sse, float(a), float(b)

    grid = np.linspace(lo, hi, n_grid)
    sse = np.array([solve(g)[0] for g in grid])
    k = int(np.argmin(sse))
    left, right = grid[max(k - 1, 0)], grid[min(k + 1, n_grid - 1)]
    g = (math.sqrt(5.0) - 1.0) / 2.0  # golden section on log tau
    c, d = right - g * (right - left), left + g * (right - left)
    fc, fd = solve(c)[0], solve(d)[0]
    for _ in range(80):
        if fc <= fd:
            right, d, fd = d, c, fc
            c = right - g * (right - left)
            fc = solve(c)[0]
        else:
            left, c, fc = c, d, fd
            d = left + g * (right - left)
            fd = solve(d)[0]
    best = min((sse[k], grid[k]), (fc, c), (fd, d))[1]
    s, a, b = solve(best)
    tau = float(np.exp(best))
    out.update(
        a=a,
        b=b * math.exp(x0 / tau),  # back to b * exp(-x / tau)
        tau=tau,
        rmse=math.sqrt(s / x.size),
        tau_at_bound=bool(k in (0, n_grid - 1)),
    )
    return out


def _relative_gain(best: Mapping[int, float | None], a: int, b: int) -> float | None:
    """(c(a) - c(b)) / c(a): the fraction of the cost at Np = a saved by going to Np = b."""
    ca, cb = best.get(a), best.get(b)
    return None if ca is None or cb is None or ca == 0 else (ca - cb) / ca


def _np_finding(
    best: Mapping[int, float | None], lowest: tuple[float, int] | None, fit: Mapping[str, Any]
) -> tuple[str, dict[str, Any]]:
    """A short finding from the data, and the numbers it quotes."""
    ok = sorted(n for n, c in best.items() if c is not None)
    failed = sorted(n for n, c in best.items() if c is None)
    if not ok:
        return "No execution converged at any Np: nothing to compare.", {}
    # The paper's claim is about Np = 12; without a converged 12, the middle converged Np.
    ref = 12 if 12 in ok else ok[len(ok) // 2]
    low, high = ok[0], ok[-1]
    gains = {
        "reference_np": ref,
        "smallest_np": low,
        "largest_np": high,
        "gain_smallest_to_reference": _relative_gain(best, low, ref),
        "gain_reference_to_largest": _relative_gain(best, ref, high),
    }
    parts = []
    g1, g2 = gains["gain_smallest_to_reference"], gains["gain_reference_to_largest"]
    if low < ref:
        parts.append(
            f"from Np = {low} to {ref} the best cost falls by {100 * g1:.1f} % "
            f"({best[low]:.2f} -> {best[ref]:.2f} J)"
            if g1 >= 0
            else f"from Np = {low} to {ref} the best cost rises by {-100 * g1:.1f} % "
            f"({best[low]:.2f} -> {best[ref]:.2f} J)"
        )
    if high > ref:
        parts.append(
            f"from Np = {ref} to {high} it falls by a further {100 * g2:.1f} % "
            f"({best[ref]:.2f} -> {best[high]:.2f} J)"
            if g2 >= 0
            else f"from Np = {ref} to {high} it rises by {-100 * g2:.1f} % "
            f"({best[ref]:.2f} -> {best[high]:.2f} J)"
        )
    text = "; ".join(parts) if parts else f"only Np = {ref} converged"
    text = text[0].upper() + text[1:] + "."
    if lowest is not None:
        text += f" Lowest cost {lowest[0]:.2f} J at Np = {lowest[1]}."
    if fit.get("tau") is not None:
        text += (
            f" Fit: c/c_min = {fit['a']:.3f} + {fit['b']:.3g} exp(-Np / {fit['tau']:.3g})"
            f" (rmse {fit['rmse']:.3f}"
            + (
                "; tau at the end of the scan, not determined by the data"
                if fit["tau_at_bound"]
                else ""
            )
            + ")."
        )
    elif fit.get("note"):
        text += f" No fit: {fit['note']}."
    if failed:
        text += f" No execution converged at Np = {', '.join(map(str, failed))}."
    return text, gains


def np_study(out_dir: PathLike) -> list[Path]:
    """Best cost against control points per joint (paper Fig. 8) over a sweep folder.

    Reads ``out_dir/sweep.json`` and every complete case folder it lists (one global search,
    an "execution", per Np and seed), and writes:

    * ``np_study.json``: ``n_ctrl`` (sorted distinct Np), ``best_cost`` (J per Np, the best
      over executions; null where none converged), ``executions`` ({case, n_ctrl, seed,
      n_starts, n_converged, best_cost (J or null), wall_s}), ``lowest_cost`` (J),
      ``normalised_best`` (best_cost / lowest_cost per Np), ``fit`` (see ``fit_exponential``,
      on every converged execution's best cost / lowest_cost), ``wall_s_total`` (s, the sum
      of the executions' own wall times), ``sweep_wall_s`` (s, sweep.json's ``wall_s`` or null),
      ``finding`` (a sentence computed from the above), ``gains``, ``missing`` (the listed
      cases without a complete folder) and ``gait``.
    * ``np_study.png``: each execution's normalised best cost (blue), the fit (red dashed),
      executions without a converged start (grey x at the top edge), the lowest (ringed).
    * ``np_study.md``: the same as a table.

    Returns:
        The files written: json, png, md.

    Raises:
        FileNotFoundError: sweep.json is missing. ValueError: a key is missing (named).
    """
    out_dir = Path(out_dir)
    sweep = read_sweep(out_dir)
    runs, missing = _complete_runs(out_dir, sweep["cases"])
    executions = []
    for run in runs:
        executions.append(
            {
                "case": run["case"],
                "n_ctrl": int(_need(run, "config.n_ctrl")),
                "seed": _get(run, "config.seed"),
                "n_starts": _get(run, "config.n_starts"),
                "n_converged": int(_get(run, "summary.n_converged", 0)),
                "best_cost": _best_cost(run),
                "wall_s": _num(_get(run, "timing.wall_s")),
            }
        )
    n_ctrl = sorted({e["n_ctrl"] for e in executions})
    best: dict[int, float | None] = {}
    for n in n_ctrl:
        costs = [
            e["best_cost"] for e in executions if e["n_ctrl"] == n and e["best_cost"] is not None
        ]
        best[n] = min(costs) if costs else None
    converged = [e for e in executions if e["best_cost"] is not None]
    lowest_exec = min(converged, key=lambda e: e["best_cost"]) if converged else None
    lowest = lowest_exec["best_cost"] if lowest_exec else None
    for e in executions:
        e["normalised"] = None if e["best_cost"] is None else e["best_cost"] / lowest
    fit = fit_exponential([e["n_ctrl"] for e in converged], [e["normalised"] for e in converged])
    finding, gains = _np_finding(
        best, (lowest, lowest_exec["n_ctrl"]) if lowest_exec else None, fit
    )
    n_failed = len(executions) - len(converged)
    if n_failed and converged:
        finding += f" {n_failed} of {len(executions)} executions found no converged start."
    cfg = runs[0].get("config", {}) if runs else {}
    summary = {
        "study": "np_study",
        "gait": {k: cfg.get(k) for k in ("robot", "stride", "width", "step_time", "n_via")},
        "n_ctrl": n_ctrl,
        "best_cost": [best[n] for n in n_ctrl],
        "executions": executions,
        "lowest_cost": lowest,
        "lowest": (
            {"case": lowest_exec["case"], "n_ctrl": lowest_exec["n_ctrl"], "cost": lowest}
            if lowest_exec
            else None
        ),
        "normalised_best": [None if best[n] is None else best[n] / lowest for n in n_ctrl],
        "fit": fit,
        "wall_s_total": float(sum(e["wall_s"] or 0.0 for e in executions)),
        "sweep_wall_s": sweep["wall_s"],
        "finding": finding,
        "gains": gains,
        "n_cases": len(sweep["cases"]),
        "n_complete": len(runs),
        "missing": missing,
    }
    written = [io.write_json(out_dir / "np_study.json", summary)]
    fig = np_study_figure(summary, title=_gait_title(runs[0] if runs else None))
    written.append(io.save_figure(fig, out_dir / "np_study.png", dpi=DPI))
    written.append(io.write_text(out_dir / "np_study.md", np_study_markdown(summary)))
    return written


def np_study_figure(summary: Mapping[str, Any], *, title: str = "") -> Figure:
    """Normalised best cost of every execution against Np, with the fit (paper Fig. 8).

    Args:
        summary: ``np_study.json``'s content.
        title: the gait, for the title.
    """
    execs = summary["executions"]
    ok = [e for e in execs if e["normalised"] is not None]
    failed = [e for e in execs if e["normalised"] is None]
    fig = Figure(figsize=(7.5, 4.6))
    ax = fig.add_subplot()
    if ok:
        ax.plot(
            [e["n_ctrl"] for e in ok],
            [e["normalised"] for e in ok],
            "o",
            color="C0",
            ms=6,
            alpha=0.8,
            label=f"best cost of an execution ({len(ok)})",
        )
        n_best = [(n, c) for n, c in zip(summary["n_ctrl"], summary["normalised_best"]) if c]
        ax.plot(*zip(*n_best), "-", color="C0", lw=0.8, alpha=0.5, label="best over executions")
        low = summary["lowest"]
        ax.plot(
            [low["n_ctrl"]],
            [1.0],
            "o",
            ms=13,
            mfc="none",
            mec="black",
            mew=1.4,
            label=f"lowest: {low['cost']:.2f} J ({low['case']})",
        )
        ax.axhline(1.0, color="0.5", ls=":", lw=0.8)
    fit = summary["fit"]
    lo, hi = (min(summary["n_ctrl"]), max(summary["n_ctrl"])) if summary["n_ctrl"] else (0, 1)
    if fit.get("tau") is not None:
        xs = np.linspace(lo, hi, 300)
        ax.plot(
            xs,
            fit["a"] + fit["b"] * np.exp(-xs / fit["tau"]),
            "--",
            color="red",
            lw=1.6,
            label=(
                f"fit: {fit['a']:.3f} + {fit['b']:.3g} exp(-Np/{fit['tau']:.3g}),"
                f" rmse {fit['rmse']:.3f}"
            ),
        )
    if ok:
        top = max(e["normalised"] for e in ok)
        ax.set_ylim(1.0 - 0.04 * (top - 1.0) - 0.005, top + 0.12 * (top - 1.0) + 0.01)
    if failed:
        # At the top edge, in axes units: a failed execution has no cost to place.
        ax.plot(
            [e["n_ctrl"] for e in failed],
            [0.97] * len(failed),
            "x",
            color="0.45",
            ms=9,
            mew=2,
            transform=ax.get_xaxis_transform(),
            clip_on=False,
            label=f"no converged start ({len(failed)})",
        )
    if not execs:
        ax.text(0.5, 0.5, "no complete execution", transform=ax.transAxes, ha="center")
    elif not ok:
        ax.text(0.5, 0.5, "no execution converged", transform=ax.transAxes, ha="center")
        ax.set_yticks([])
    ax.set_xticks(summary["n_ctrl"])
    ax.set_xlim(lo - 0.8, hi + 0.8)
    ax.set_xlabel("control points per joint Np")
    ax.set_ylabel("best cost / lowest cost found")
    note = f", {len(summary['missing'])} of {summary['n_cases']} cases incomplete"
    ax.set_title(
        f"{title}: best cost against Np" + (note if summary["missing"] else ""),
        fontsize="medium",
    )
    ax.grid(alpha=0.3)
    if ax.get_legend_handles_labels()[0]:  # below the axes: never over a marker
        ax.legend(fontsize="small", loc="upper center", bbox_to_anchor=(0.5, -0.14), ncols=2)
    return fig


def np_study_markdown(summary: Mapping[str, Any]) -> str:
    """``np_study.md``: the finding, the per-Np table and the executions."""
    g = summary.get("gait", {})
    lines = [f"# How many control points per joint: {g.get('robot', '')}".rstrip(), ""]
    lines += [summary["finding"], ""]
    fit = summary["fit"]
    if fit.get("tau") is not None:
        lines += [
            f"Fit `{fit['formula']}` on {fit['fitted_on']} executions: a = {fit['a']:.4f},"
            f" b = {fit['b']:.4g}, tau = {fit['tau']:.4g}, rmse = {fit['rmse']:.4f}"
            + (
                " (tau at the end of the scan: not determined by the data)"
                if fit.get("tau_at_bound")
                else ""
            ),
            "",
        ]
    by_np = {}
    for e in summary["executions"]:
        by_np.setdefault(e["n_ctrl"], []).append(e)
    rows = []
    for n, c, r in zip(summary["n_ctrl"], summary["best_cost"], summary["normalised_best"]):
        es = by_np[n]
        rows.append(
            (
                n,
                len(es),
                sum(e["n_converged"] for e in es),
                sum(e["n_starts"] or 0 for e in es),
                _fmt(c, "{:.3f}") or "no converged start",
                _fmt(r, "{:.4f}"),
                _fmt(sum(e["wall_s"] or 0 for e in es), "{:.0f}"),
            )
        )
    lines += _md_table(
        ("Np", "executions", "converged", "starts", "best (J/step)", "best / lowest", "wall (s)"),
        rows,
        "rrrrrrr",
    )
    lines += ["## Executions", ""]
    lines += _md_table(
        ("case", "Np", "seed", "converged", "best (J/step)", "wall (s)"),
        [
            (
                e["case"],
                e["n_ctrl"],
                e["seed"],
                f"{e['n_converged']}/{e['n_starts']}",
                _fmt(e["best_cost"], "{:.3f}") or "no converged start",
                _fmt(e["wall_s"], "{:.0f}"),
            )
            for e in summary["executions"]
        ],
        "lrrrrr",
    )
    lines += [_wall_sentence(summary), ""]
    if summary["missing"]:
        lines += [f"Incomplete cases (not used): {', '.join(summary['missing'])}.", ""]
    lines += ["![np_study](np_study.png)", ""]
    return "\n".join(lines)


# --- the gait library ---------------------------------------------------------------------


def _axis(values: Sequence[float]) -> list[float]:
    """Sorted distinct values, those within GRID_TOL merged."""
    out: list[float] = []
    for v in sorted(values):
        if not out or v - out[-1] > GRID_TOL:
            out.append(float(v))
    return out


def _index(axis: Sequence[float], v: float) -> int:
    return int(np.argmin(np.abs(np.asarray(axis) - v)))


def _sim_columns(folder: Path | None) -> dict[str, Any]:
    """Closed-loop columns from the case's sim.json (``jaxwalk simulate``), if there is one."""
    sim = records.read_sim(folder) if folder is not None and (folder / "sim.json").is_file() else {}
    return {
        "sim_steps": sim.get("steps_completed"),
        "sim_fell": sim.get("fell"),
        "sim_cost_per_step": _num(sim.get("executed_cost_mean")),
    }


def _library_row(run: Mapping[str, Any]) -> dict[str, Any]:
    ws = _get(run, "summary.warm_start", {})
    n_conv = int(_get(run, "summary.n_converged", 0))
    return {
        "stride": float(_need(run, "config.stride")),
        "step_time": float(_need(run, "config.step_time")),
        "width": _num(_get(run, "config.width")),
        "n_ctrl": _get(run, "config.n_ctrl"),
        "best_cost": _best_cost(run),
        "cost_of_transport": (_num(_get(run, "summary.cost_of_transport")) if n_conv else None),
        "converged": n_conv > 0,
        "n_converged": n_conv,
        "wall_s": _num(_get(run, "timing.wall_s")),
        "case": run["case"],
        "n_starts": _get(run, "config.n_starts"),
        "warm_source": ws.get("source"),
        "n_warm": ws.get("n_warm"),
        "best_from": ws.get("best_from"),
        **_sim_columns(run.get("dir")),
        # not in the CSV, only in library.json
        "n_warm_converged": ws.get("n_warm_converged"),
        "n_random_converged": ws.get("n_random_converged"),
        "best_random_cost": _num(ws.get("best_random_cost")),
    }


def _csv_cell(v: Any) -> str:
    if v is None:
        return ""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return repr(v) if math.isfinite(v) else ""
    return str(v)


def library(out_dir: PathLike) -> list[Path]:
    """A gait library's table, grid and heat maps, over the grid points of a sweep folder.

    Reads ``out_dir/sweep.json`` and every complete case folder it lists, and writes:

    * ``library.csv``: one row per complete grid point, columns ``LIBRARY_COLUMNS``
      (best_cost in J, cost_of_transport dimensionless, wall_s in s; ``converged`` true/false;
      an empty field where a value is missing).
    * ``library.json``: ``strides`` (m) and ``step_times`` (s), the 2-D (step times x strides)
      arrays ``best_cost`` (J), ``cost_of_transport``, ``status`` ("converged",
      "uncertified": complete with no certified start, "missing": no complete case) and
      ``case``; the per-point rows with their warm-start counts; ``wall_s_total`` (s, the sum of
      the points' own wall times), ``sweep_wall_s`` (s, sweep.json's ``wall_s`` or null) and
      ``missing``.
    * ``library.png``: heat maps of the best cost and the cost of transport.
    * ``library.md``: a table.

    The grid's axes are the distinct strides and step times of the complete points (values
    closer than 1e-9 are one); a point of the grid with no complete case is "missing".
    If a folder ``<out_dir>_cold`` exists beside ``out_dir`` (the cold reference of
    sweeps/library_cold.toml), ``warm_vs_cold(out_dir, <out_dir>_cold)`` is written too.

    Returns:
        The files written: csv, json, png, md (and warm_vs_cold.json).

    Raises:
        FileNotFoundError: sweep.json is missing. ValueError: a key is missing, or two cases
            share a (stride, step time) (named).
    """
    out_dir = Path(out_dir)
    sweep = read_sweep(out_dir)
    runs, missing = _complete_runs(out_dir, sweep["cases"])
    rows = [_library_row(run) for run in runs]
    strides = _axis([r["stride"] for r in rows])
    times = _axis([r["step_time"] for r in rows])
    shape = (len(times), len(strides))
    cost = np.full(shape, None, dtype=object)
    cot = np.full(shape, None, dtype=object)
    status = np.full(shape, "missing", dtype=object)
    case = np.full(shape, None, dtype=object)
    for r in rows:
        i, j = _index(times, r["step_time"]), _index(strides, r["stride"])
        if case[i, j] is not None:
            raise io.InputError(
                f"{out_dir}: cases '{case[i, j]}' and '{r['case']}' are the same grid point "
                f"(stride {r['stride']} m, step time {r['step_time']} s); a library holds one "
                "case per point"
            )
        case[i, j] = r["case"]
        status[i, j] = "converged" if r["converged"] else "uncertified"
        cost[i, j], cot[i, j] = r["best_cost"], r["cost_of_transport"]

    text = _stdio.StringIO()
    writer = csv.writer(text, lineterminator="\n")
    writer.writerow(LIBRARY_COLUMNS)
    for r in rows:
        writer.writerow([_csv_cell(r[c]) for c in LIBRARY_COLUMNS])
    written = [io.write_text(out_dir / "library.csv", text.getvalue())]

    cfg = runs[0].get("config", {}) if runs else {}
    n_conv_points = sum(r["converged"] for r in rows)
    warm_rows = [r for r in rows if r["n_warm"]]
    summary = {
        "study": "library",
        "gait": {k: cfg.get(k) for k in ("robot", "width", "n_ctrl", "n_via", "init")},
        "strides": strides,
        "step_times": times,
        "best_cost": cost.tolist(),
        "cost_of_transport": cot.tolist(),
        "status": status.tolist(),
        "case": case.tolist(),
        "points": [
            {
                k: r[k]
                for k in (
                    "case",
                    "stride",
                    "step_time",
                    "n_ctrl",
                    "n_starts",
                    "n_converged",
                    "best_cost",
                    "cost_of_transport",
                    "wall_s",
                )
            }
            | {
                "warm_start": {
                    k: r[k]
                    for k in (
                        "warm_source",
                        "n_warm",
                        "n_warm_converged",
                        "n_random_converged",
                        "best_from",
                        "best_random_cost",
                    )
                }
            }
            for r in rows
        ],
        "n_points": len(sweep["cases"]),
        "n_complete": len(rows),
        "n_converged_points": n_conv_points,
        "n_warm_started": len(warm_rows),
        "n_best_from_warm": sum(r["best_from"] == "warm" for r in rows),
        "wall_s_total": float(sum(r["wall_s"] or 0.0 for r in rows)),
        "sweep_wall_s": sweep["wall_s"],
        "missing": missing,
    }
    written.append(io.write_json(out_dir / "library.json", summary))
    fig = library_figure(summary, title=_library_title(cfg))
    written.append(io.save_figure(fig, out_dir / "library.png", dpi=DPI))
    written.append(io.write_text(out_dir / "library.md", library_markdown(summary)))
    cold = out_dir.with_name(out_dir.name + "_cold")
    if cold.is_dir() and any(records.case_complete(p) for p in cold.iterdir()):
        written.append(warm_vs_cold(out_dir, cold))
    return written


def _library_title(cfg: Mapping[str, Any]) -> str:
    parts = [
        cfg.get("robot"),
        _fmt(_get(cfg, "width"), "width {:.3g} m"),
        _fmt(_get(cfg, "n_ctrl"), "Np {:.0f}"),
    ]
    return "gait library" + (": " + ", ".join(p for p in parts if p) if cfg else "")


def _heat_map(ax, fig, values, status, strides, times, *, label: str, fmt: str, cmap: str):
    """One heat map on ``ax``: values (rows: step times, cols: strides) with status cells."""
    data = np.array([[np.nan if v is None else float(v) for v in row] for row in values])
    ny, nx = data.shape
    finite = data[np.isfinite(data)]
    norm = Normalize(*(finite.min(), finite.max())) if finite.size else Normalize(0, 1)
    if finite.size and norm.vmin == norm.vmax:  # one value: a range around it, for the colours
        pad = 0.5 * abs(norm.vmin) + 1e-9
        norm = Normalize(norm.vmin - pad, norm.vmax + pad)
    mesh = ax.pcolormesh(
        np.arange(nx + 1) - 0.5,
        np.arange(ny + 1) - 0.5,
        np.ma.masked_invalid(data),
        cmap=cmap,
        norm=norm,
        edgecolors="white",
        linewidth=1.5,
    )
    colormap = mesh.get_cmap()
    for i in range(ny):
        for j in range(nx):
            if status[i][j] == "uncertified":
                ax.add_patch(Rectangle((j - 0.5, i - 0.5), 1, 1, fc="0.7", ec="white", lw=1.5))
                ax.text(j, i, "x", ha="center", va="center", fontsize=16, color="0.25")
            elif status[i][j] == "missing":
                ax.add_patch(
                    Rectangle((j - 0.5, i - 0.5), 1, 1, fc="white", ec="0.6", hatch="///", lw=0.8)
                )
                ax.text(
                    j,
                    i,
                    "no complete\ncase",
                    ha="center",
                    va="center",
                    fontsize="x-small",
                    color="0.3",
                    bbox={"fc": "white", "ec": "none", "pad": 1},
                )
            elif np.isfinite(data[i, j]):
                r, g, b, _ = colormap(norm(data[i, j]))
                dark = 0.299 * r + 0.587 * g + 0.114 * b < 0.5
                ax.text(
                    j,
                    i,
                    fmt.format(data[i, j]),
                    ha="center",
                    va="center",
                    fontsize="small",
                    color="white" if dark else "black",
                )
    ax.set_xticks(range(nx), [f"{s:.3g}" for s in strides])
    ax.set_yticks(range(ny), [f"{t:.3g}" for t in times])
    ax.set_xlim(-0.5, nx - 0.5)
    ax.set_ylim(-0.5, ny - 0.5)
    ax.set_xlabel("stride l (m)")
    ax.set_ylabel("step time (s)")
    ax.set_title(label, fontsize="medium")
    ax.set_aspect("auto")
    fig.colorbar(mesh, ax=ax, fraction=0.06, pad=0.03, label=label)


def library_figure(summary: Mapping[str, Any], *, title: str = "gait library") -> Figure:
    """Heat maps over stride x step time: best cost (left) and cost of transport (right).

    Infeasible points (no converged start) are grey with an x; points without a complete
    case are hatched and counted in the title.

    Args:
        summary: ``library.json``'s content.
        title: the figure's title.
    """
    strides, times = summary["strides"], summary["step_times"]
    fig = Figure(figsize=(12.5, 0.9 * max(len(times), 2) + 2.2), layout="constrained")
    left, right = fig.subplots(1, 2)
    if not strides:
        for ax in (left, right):
            ax.text(0.5, 0.5, "no complete grid point", transform=ax.transAxes, ha="center")
    else:
        _heat_map(
            left,
            fig,
            summary["best_cost"],
            summary["status"],
            strides,
            times,
            label="best cost (J/step)",
            fmt="{:.2f}",
            cmap="viridis",
        )
        _heat_map(
            right,
            fig,
            summary["cost_of_transport"],
            summary["status"],
            strides,
            times,
            label="cost of transport E / (m g l)",
            fmt="{:.3f}",
            cmap="magma",
        )
    handles = [
        Patch(fc="0.7", ec="white", label="x: no certified start"),
        Patch(fc="white", ec="0.6", hatch="///", label="no complete case"),
    ]
    fig.legend(
        handles=handles, loc="outside lower center", ncols=2, fontsize="small", frameon=False
    )
    n_missing = len(summary["missing"])
    note = (
        f" ({n_missing} of {summary['n_points']} points incomplete)"
        if n_missing
        else f" ({summary['n_converged_points']} of {summary['n_points']} points converged)"
    )
    fig.suptitle(title + note)
    return fig


def library_markdown(summary: Mapping[str, Any]) -> str:
    """``library.md``: one row per grid point."""
    lines = [f"# Gait library: {summary['gait'].get('robot') or ''}".rstrip(), ""]
    lines += [
        f"{summary['n_complete']} of {summary['n_points']} grid points complete,"
        f" {summary['n_converged_points']} with a converged gait; {summary['n_warm_started']}"
        f" warm-started, the best gait came from a warm start at {summary['n_best_from_warm']}."
        f" {_wall_sentence(summary)}",
        "",
    ]
    rows = []
    for p in summary["points"]:
        ws = p["warm_start"]
        rows.append(
            (
                p["case"],
                _fmt(p["stride"], "{:.3f}"),
                _fmt(p["step_time"], "{:.2f}"),
                f"{p['n_converged']}/{p['n_starts']}",
                _fmt(p["best_cost"], "{:.2f}") or "no certified start",
                _fmt(p["cost_of_transport"], "{:.4f}"),
                ws["warm_source"] and f"{ws['n_warm']} from {ws['warm_source']}",
                ws["best_from"],
                _fmt(p["wall_s"], "{:.0f}"),
            )
        )
    lines += _md_table(
        (
            "case",
            "stride (m)",
            "step (s)",
            "converged",
            "best (J/step)",
            "CoT",
            "warm starts",
            "best from",
            "wall (s)",
        ),
        rows,
        "lrrrrrllr",
    )
    if summary["missing"]:
        lines += [f"Incomplete points (not used): {', '.join(summary['missing'])}.", ""]
    lines += ["![library](library.png)", ""]
    return "\n".join(lines)


def _case_runs(folder: Path) -> dict[str, dict]:
    """run.json (with ``case`` and ``dir``) of every complete case folder in ``folder``."""
    return {
        p.name: {"case": p.name, "dir": p, **records.read_run(p)}
        for p in sorted(folder.iterdir())
        if records.case_complete(p)
    }


def _median(values: Sequence[float | None]) -> float | None:
    vals = [v for v in values if v is not None]
    return float(np.median(vals)) if vals else None


def _side(run: Mapping[str, Any]) -> dict[str, Any]:
    """One side of a warm-vs-cold pair: best cost (J), times (s) and counts."""
    return {
        "best_cost": _best_cost(run),
        "wall_s": _num(_get(run, "timing.wall_s")),
        "solve_s": _num(_get(run, "timing.solve_s")),
        "n_starts": _get(run, "config.n_starts"),
        "n_converged": int(_get(run, "summary.n_converged", 0)),
    }


def warm_vs_cold(library_dir: PathLike, cold_dir: PathLike) -> Path:
    """Compare the library's warm-started cases with cold searches of the same grid points.

    A point is compared where ``cold_dir/<name>`` and ``library_dir/<name>`` are both complete
    and agree in gait (stride, width, step time, Np, robot); disagreeing pairs are listed in
    ``skipped`` with the reason. Writes ``library_dir/warm_vs_cold.json``: per-point ``rows``
    (cold: best_cost J, wall_s, solve_s, n_starts, n_converged; warm: the same plus n_warm,
    best_from, best_random_cost (the best of the warm case's random starts alone), source;
    ``wall_ratio`` = warm / cold wall time, ``cost_diff`` = warm - cold best cost in J,
    ``rel_cost_diff`` = cost_diff / cold), the medians of ``wall_ratio`` and ``cost_diff``, and
    ``n_warm_as_good``: the points where the warm case converged and its best is within 1 % of
    the cold best or lower (or the cold search found nothing).

    Wall times include each case's compile (cached or not) and MuJoCo re-check, so the ratio
    is what a user waits, not the solver alone; ``solve_ratio`` is given beside it.

    Returns:
        The path of warm_vs_cold.json.

    Raises:
        FileNotFoundError: a folder is missing (named).
    """
    library_dir, cold_dir = Path(library_dir), Path(cold_dir)
    for folder in (library_dir, cold_dir):
        if not folder.is_dir():
            raise io.MissingInput(f"{folder}: no such folder")
    cold_runs, warm_runs = _case_runs(cold_dir), _case_runs(library_dir)
    rows, skipped = [], []
    for name, cold in cold_runs.items():
        warm = warm_runs.get(name)
        if warm is None:
            skipped.append({"case": name, "reason": f"no complete case {library_dir / name}"})
            continue
        differ = [
            k
            for k in ("robot", "stride", "width", "step_time", "n_ctrl", "n_via")
            if _get(cold, f"config.{k}") != _get(warm, f"config.{k}")
        ]
        if differ:
            skipped.append({"case": name, "reason": f"configs differ in {', '.join(differ)}"})
            continue
        c, w = _side(cold), _side(warm)
        ws = _get(warm, "summary.warm_start", {})
        w |= {
            "n_warm": ws.get("n_warm"),
            "source": ws.get("source"),
            "best_from": ws.get("best_from"),
            "best_random_cost": _num(ws.get("best_random_cost")),
        }
        both = c["best_cost"] is not None and w["best_cost"] is not None
        diff = w["best_cost"] - c["best_cost"] if both else None
        rows.append(
            {
                "case": name,
                "stride": _get(cold, "config.stride"),
                "step_time": _get(cold, "config.step_time"),
                "cold": c,
                "warm": w,
                "wall_ratio": (
                    w["wall_s"] / c["wall_s"] if w["wall_s"] is not None and c["wall_s"] else None
                ),
                "solve_ratio": (
                    w["solve_s"] / c["solve_s"]
                    if w["solve_s"] is not None and c["solve_s"]
                    else None
                ),
                "cost_diff": diff,
                "rel_cost_diff": diff / c["best_cost"] if both and c["best_cost"] else None,
                "warm_as_good": (
                    w["best_cost"] is not None
                    and (c["best_cost"] is None or w["best_cost"] <= (1 + WITHIN) * c["best_cost"])
                ),
            }
        )
    result = {
        "library_dir": str(library_dir),
        "cold_dir": str(cold_dir),
        "rows": rows,
        "n_compared": len(rows),
        "median_wall_ratio": _median([r["wall_ratio"] for r in rows]),
        "median_solve_ratio": _median([r["solve_ratio"] for r in rows]),
        "median_cost_diff": _median([r["cost_diff"] for r in rows]),
        "median_rel_cost_diff": _median([r["rel_cost_diff"] for r in rows]),
        "n_warm_as_good": sum(r["warm_as_good"] for r in rows),
        "as_good_means": (
            f"warm converged and its best cost <= (1 + {WITHIN}) x the cold best cost, "
            "or the cold search converged nowhere"
        ),
        "skipped": skipped,
    }
    return io.write_json(library_dir / "warm_vs_cold.json", result)


# --- entry points -------------------------------------------------------------------------

_WRITERS = {"np_study": np_study, "library": library}
_MARKDOWN = {
    "np_study": ("np_study.json", np_study_markdown),
    "library": ("library.json", library_markdown),
}


def write_study(out_dir: PathLike) -> list[Path]:
    """Write the study files of a sweep folder, as its ``sweep.json`` ``study`` says.

    Returns:
        The files written; [] where the sweep has no study (``study`` null).

    Raises:
        FileNotFoundError: ``out_dir/sweep.json`` is missing. ValueError: it lacks a key or
            names an unknown study (named).
    """
    sweep = read_sweep(out_dir)
    if sweep["study"] is None:
        return []
    return _WRITERS[sweep["study"]](out_dir)


def markdown(out_dir: PathLike) -> str:
    """The study's markdown summary, from the study's JSON file already written.

    Returns:
        The markdown text; "" where the sweep has no study.

    Raises:
        FileNotFoundError: sweep.json or the study's JSON file is missing (named; run
            ``write_study`` first).
    """
    out_dir = Path(out_dir)
    study = read_sweep(out_dir)["study"]
    if study is None:
        return ""
    name, render = _MARKDOWN[study]
    return render(io.read_json(out_dir / name))
