"""A gait library folder as an object: look up, load and interpolate gaits over stride x step time.

A library folder is what ``jaxwalk sweep sweeps/library.toml --out DIR`` writes: one case folder
per (stride, step time) grid point (run.json, solutions.npz, best.npz; see ``jaxwalk.io``) and
``sweep.json``. ``GaitLibrary.load(DIR)`` reads the metadata of every complete point;
``trajectory`` loads one point's best gait; ``warm_start`` gives control points for any gait
inside the grid, as a starting guess for a new search::

    lib = GaitLibrary.load("out/library")
    guess = lib.warm_start(0.21, 0.9)                 # (12, Np), a guess, not a solution
    global_search(problem, ..., warm_ctrl=guess[None])  # jaxwalk.search, one warm start

Like ``jaxwalk.report`` this module reads saved files only and never imports jax.
"""

from __future__ import annotations

import dataclasses
import math
import os
from pathlib import Path
from typing import Any

import numpy as np

from jaxwalk import io, records

__all__ = ["GaitLibrary", "GridPoint"]

GRID_TOL = 1e-9  # a (stride, step time) within this of a grid value is on the grid
# Distance between gaits for "nearest", in these units (as the sweep's warm-start source).
STRIDE_UNIT = 0.1  # m
STEP_TIME_UNIT = 0.2  # s

PathLike = str | os.PathLike[str]


@dataclasses.dataclass(frozen=True)
class GridPoint:
    """Metadata of one complete grid point, from its run.json.

    Attributes:
        case: case name (folder name).
        folder: the case folder.
        stride: l, m.
        step_time: s.
        width: w, m (None where run.json lacks it).
        n_ctrl: control points per joint Np.
        n_starts: starts of its global search.
        n_converged: certified starts (certify.py); 0: no certified start (infeasible, or the
            search did not certify one within its budget).
        best_cost: best certified energy per step, J; None where there is none.
        cost_of_transport: best cost / (m g l); None where there is no certified start.
    """

    case: str
    folder: Path
    stride: float
    step_time: float
    width: float | None
    n_ctrl: int
    n_starts: int | None
    n_converged: int
    best_cost: float | None
    cost_of_transport: float | None

    @property
    def converged(self) -> bool:
        """True iff at least one start converged (the point has a gait)."""
        return self.n_converged > 0


def _point(folder: Path) -> GridPoint:
    run = records.read_run(folder)
    cfg, summary = run["config"], run["summary"]
    n_conv = summary["n_converged"]

    def num(x: Any) -> float | None:
        return float(x) if isinstance(x, (int, float)) and math.isfinite(x) else None

    return GridPoint(
        case=folder.name,
        folder=folder,
        stride=float(cfg["stride"]),
        step_time=float(cfg["step_time"]),
        width=num(cfg.get("width")),
        n_ctrl=int(cfg["n_ctrl"]),
        n_starts=cfg.get("n_starts"),
        n_converged=n_conv,
        best_cost=num(summary.get("best_cost")) if n_conv else None,
        cost_of_transport=num(summary.get("cost_of_transport")) if n_conv else None,
    )


def _axis(values) -> tuple[float, ...]:
    out: list[float] = []
    for v in sorted(values):
        if not out or v - out[-1] > GRID_TOL:
            out.append(float(v))
    return tuple(out)


@dataclasses.dataclass(frozen=True)
class GaitLibrary:
    """The complete grid points of a gait library folder.

    Attributes:
        folder: the library folder.
        strides: (nx,) sorted distinct strides of the complete points, m.
        step_times: (ny,) sorted distinct step times, s.
        points: every complete point's metadata, in sweep order.
        missing: case names listed in sweep.json without a complete case folder.
    """

    folder: Path
    strides: tuple[float, ...]
    step_times: tuple[float, ...]
    points: tuple[GridPoint, ...]
    missing: tuple[str, ...] = ()

    @classmethod
    def load(cls, folder: PathLike) -> GaitLibrary:
        """Read a library folder's metadata (the arrays are read on demand).

        The cases are those ``folder/sweep.json`` lists; without sweep.json, every complete
        case folder in ``folder``. Incomplete listed cases are kept in ``missing``.

        Raises:
            FileNotFoundError: the folder is missing, or holds no complete case folder (the
                message names the folder and the files a case needs).
            ValueError: sweep.json or a run.json does not parse or lacks a key (named); two
                cases are the same (stride, step time) point.
        """
        folder = Path(folder)
        if not folder.is_dir():
            raise io.MissingInput(f"{folder}: no such gait library folder")
        sweep_path = folder / "sweep.json"
        if sweep_path.is_file():
            names = records.read_sweep(folder)["cases"]
        else:
            names = sorted(p.name for p in folder.iterdir() if p.is_dir())
        complete = [n for n in names if records.case_complete(folder / n)]
        missing = tuple(n for n in names if n not in complete) if sweep_path.is_file() else ()
        if not complete:
            listed = ", ".join(names[:4]) + (", ..." if len(names) > 4 else "")
            where = (
                f"sweep.json lists {listed or 'no case'}"
                if sweep_path.is_file()
                else ("there is no sweep.json")
            )
            raise io.MissingInput(
                f"{folder}: no complete case folder (a case folder needs "
                f"{', '.join(io.CASE_FILES)}; {where})"
            )
        points = tuple(_point(folder / n) for n in complete)
        widths = sorted({p.width for p in points if p.width is not None})
        if len(widths) > 1:  # a library is a stride x step-time grid at one width
            raise io.InputError(
                f"{folder}: the cases have different widths {widths} m; a gait library is a "
                "grid over stride and step time at one width"
            )
        strides = _axis(p.stride for p in points)
        times = _axis(p.step_time for p in points)
        seen: dict[tuple[int, int], str] = {}
        for p in points:
            key = (
                int(np.argmin(np.abs(np.subtract(strides, p.stride)))),
                int(np.argmin(np.abs(np.subtract(times, p.step_time)))),
            )
            if key in seen:
                raise io.InputError(
                    f"{folder}: cases '{seen[key]}' and '{p.case}' are the same grid point "
                    f"(stride {p.stride} m, step time {p.step_time} s)"
                )
            seen[key] = p.case
        return cls(folder=folder, strides=strides, step_times=times, points=points, missing=missing)

    # --- lookup ---------------------------------------------------------------------------

    def _find(self, stride: float, step_time: float) -> GridPoint | None:
        for p in self.points:
            if abs(p.stride - stride) <= GRID_TOL and abs(p.step_time - step_time) <= GRID_TOL:
                return p
        return None

    def _distance(self, p: GridPoint, stride: float, step_time: float) -> float:
        # L1 in units of 0.1 m and 0.2 s, as jaxwalk.search.warm_start_source measures it.
        return abs(p.stride - stride) / STRIDE_UNIT + abs(p.step_time - step_time) / STEP_TIME_UNIT

    def _range(self) -> str:
        return (
            f"stride {self.strides[0]:g} .. {self.strides[-1]:g} m, step time "
            f"{self.step_times[0]:g} .. {self.step_times[-1]:g} s"
        )

    def point(self, stride: float, step_time: float) -> Path:
        """The case folder of the grid point (stride m, step_time s), within 1e-9.

        Raises:
            ValueError: not a complete grid point; the message names the nearest grid points.
        """
        p = self._find(stride, step_time)
        if p is None:
            near = sorted(self.points, key=lambda q: self._distance(q, stride, step_time))[:4]
            listed = ", ".join(f"({q.stride:g} m, {q.step_time:g} s) {q.case}" for q in near)
            raise io.InputError(
                f"{self.folder}: (stride {stride:g} m, step time {step_time:g} s) is not a "
                f"complete grid point of the library ({self._range()}); nearest grid points: "
                f"{listed}"
            )
        return p.folder

    def grid_point(self, stride: float, step_time: float) -> GridPoint:
        """The metadata of the grid point (stride m, step_time s); ValueError as ``point``."""
        self.point(stride, step_time)
        return self._find(stride, step_time)

    def trajectory(self, stride: float, step_time: float) -> dict[str, np.ndarray]:
        """The best gait of a grid point: its best.npz arrays.

        Returns:
            e.g. ``t`` (K,) s, ``qpos`` (K, nq), ``qvel``, ``qacc``, ``tau`` (K, 12) N m,
            ``wrench`` (K, 6), ``zmp`` (K, 2) m, ``com`` (K, 3) m, ``cost`` () J, ``ctrl``
            (12, Np) rad.

        Raises:
            ValueError: not a grid point (see ``point``), or the point has no certified start
                (its best.npz is the least infeasible start, not a gait).
        """
        p = self.grid_point(stride, step_time)
        if not p.converged:
            raise io.InputError(
                f"{p.folder}: grid point (stride {p.stride:g} m, step time {p.step_time:g} s) "
                "has no certified start (no gait)"
            )
        return io.read_npz(p.folder / "best.npz")

    def _ctrl(self, p: GridPoint) -> np.ndarray:
        path = p.folder / "best.npz"
        best = io.read_npz(path)
        if "ctrl" not in best:
            raise io.InputError(f"{path}: lacks array 'ctrl' (the best control points, (12, Np))")
        return np.asarray(best["ctrl"], dtype=float)

    def warm_start(self, stride: float, step_time: float) -> np.ndarray:
        """Control points for a gait anywhere inside the grid, as a starting guess.

        Where the 4 grid points around (stride, step_time) (fewer on a grid line or point) all
        converged with the same Np, their best control points are interpolated bilinearly in
        stride and step time; on a grid point that is exactly its own best ``ctrl``. Otherwise
        the best ``ctrl`` of the nearest converged grid point is returned (L1 distance in units
        of 0.1 m of stride and 0.2 s of step time; ties: the first in sweep order).

        The result is a starting guess, not a solution: the interpolated gait satisfies none of
        the constraints of the new (stride, step time) by construction. It is periodic, though:
        the periodic boundary structure (eq. 19: the first 3 control points of a joint are the
        mirrored last 3 of its partner) is linear and homogeneous, so any weighted sum of
        periodic control points stays periodic. Pass it to
        ``jaxwalk.search.global_search(..., warm_ctrl=ctrl[None])`` or solve from it.

        Args:
            stride: l, m, within the grid's stride range.
            step_time: s, within the grid's step-time range.

        Returns:
            (12, Np) control points, rad (a new array).

        Raises:
            ValueError: (stride, step_time) outside the grid (the message names the range), or
                no grid point converged.
        """
        s0, s1 = self.strides[0], self.strides[-1]
        t0, t1 = self.step_times[0], self.step_times[-1]
        inside_s = s0 - GRID_TOL <= stride <= s1 + GRID_TOL
        if not (inside_s and t0 - GRID_TOL <= step_time <= t1 + GRID_TOL):
            raise io.InputError(
                f"{self.folder}: (stride {stride:g} m, step time {step_time:g} s) is outside the "
                f"library's grid: {self._range()}"
            )
        weights = self._bilinear_weights(stride, step_time)
        corners = {k: self._find(self.strides[k[0]], self.step_times[k[1]]) for k in weights}
        usable = all(p is not None and p.converged for p in corners.values()) and (
            len({p.n_ctrl for p in corners.values()}) == 1
        )
        if usable:
            if len(weights) == 1:  # on a grid point: its own ctrl, exactly
                return self._ctrl(next(iter(corners.values())))
            ctrls = {k: self._ctrl(p) for k, p in corners.items()}
            if len({c.shape for c in ctrls.values()}) == 1:
                return sum(w * ctrls[k] for k, w in weights.items())
        ok = [p for p in self.points if p.converged]
        if not ok:
            raise io.InputError(f"{self.folder}: no grid point converged; nothing to start from")
        nearest = min(ok, key=lambda p: self._distance(p, stride, step_time))  # first on ties
        return self._ctrl(nearest)

    def _bilinear_weights(self, stride: float, step_time: float) -> dict[tuple[int, int], float]:
        """{(stride index, step-time index): weight} of the cell around the point, weights > 0."""

        def bracket(axis: tuple[float, ...], v: float) -> list[tuple[int, float]]:
            a = np.asarray(axis)
            hit = np.flatnonzero(np.abs(a - v) <= GRID_TOL)
            if hit.size:
                return [(int(hit[0]), 1.0)]
            hi = int(np.searchsorted(a, v))
            lo = hi - 1
            u = (v - a[lo]) / (a[hi] - a[lo])
            return [(lo, 1.0 - u), (hi, u)]

        return {
            (i, j): wi * wj
            for i, wi in bracket(self.strides, stride)
            for j, wj in bracket(self.step_times, step_time)
        }

    def __len__(self) -> int:
        return len(self.points)
