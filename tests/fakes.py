"""Small records for tests that build case folders by hand: each one what `jaxwalk.records`
accepts, with the fields a test names put over plain defaults."""

from jaxwalk.config import CaseConfig

JOINTS = ("hip_yaw", "hip_roll", "hip_pitch", "knee", "ankle_pitch", "ankle_roll")
LEG_JOINTS = [f"{side}_{j}" for side in ("left", "right") for j in JOINTS]


def run_record(config=None, summary=None, robot=None, timing=None, **top) -> dict:
    """A run.json: `config` over CaseConfig's defaults (named by config['name'] or 'case'), and
    `summary`, `robot`, `timing` over minimal required fields; `top` adds top-level keys."""
    config = dict(config or {})
    base = CaseConfig(name=config.get("name", "case")).to_dict()
    cfg = {**base, **config}
    n_conv = (summary or {}).get("n_converged", 1)
    return {
        "config": cfg,
        "robot": {
            "mjcf": "assets/biped12/biped12.xml",
            "stance_site": "left_sole",
            "swing_site": "right_sole",
            "leg_joints": LEG_JOINTS,
            "mass": 50.0,
            **(robot or {}),
        },
        "timing": {
            "wall_s": 1.0,
            "compile_s": 0.5,
            "solve_s": 0.5,
            "iterations": {"outer": 1, "inner": 1},
            "device": "TFRT_CPU_0",
            "dtype": "float64",
            **(timing or {}),
        },
        "summary": {
            "n_converged": n_conv,
            "best_cost": 5.0 if n_conv else None,
            "best_index": 0 if n_conv else -1,
            "cost_of_transport": 0.03 if n_conv else None,
            "versions": {"jaxwalk": "0.1.0"},
            **(summary or {}),
        },
        **top,
    }


def sim_record(**over) -> dict:
    """A sim.json of a walk that completed 10 steps, with `over` put over it."""
    return {
        "case": "case",
        "start": 0,
        "stride": 0.3,
        "width": 0.18,
        "step_time": 0.8,
        "planned_cost": 5.0,
        "steps_completed": 10,
        "fell": False,
        "fell_time": None,
        "executed_cost_per_step": [6.0] * 10,
        "executed_cost_mean": 6.0,
        "trials": [],
        "trials_summary": {
            "n": 0,
            "n_fell": 0,
            "n_walked_all_steps": 0,
            "cost_per_step_median": None,
        },  # fmt: skip
        "settings": {},
        "filmstrip": None,
        "wall_s_total": 1.0,
        **over,
    }
