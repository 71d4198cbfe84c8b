"""Sweep files: defaults, merging, and one clear error per problem."""

import dataclasses
import json
import math
from pathlib import Path

import pytest

from jaxwalk import config
from jaxwalk.config import (
    CaseConfig,
    ConfigError,
    Constraints,
    Solver,
    check_against_robot,
    load_sweep,
)

REPO = Path(__file__).resolve().parents[1]

# biped12 (docs/robot.md): hip centre to sole 0.40 + 0.40 + 0.10 m, hips at +-0.09 m,
# sole 0.095 m wide, knee 0..2.2 rad.
BIPED12 = {
    "leg_reach": 0.90,
    "hip_half_width": 0.09,
    "sole_half_width": 0.0475,
    "knee_limits": (0.0, 2.2),
}


def sweep(tmp_path, text, name="x.toml"):
    path = tmp_path / name
    path.write_text(text)
    return path


def error(tmp_path, text, **kwargs):
    with pytest.raises(ConfigError) as info:
        load_sweep(sweep(tmp_path, text), **kwargs)
    return str(info.value)


def test_every_field_has_exactly_one_rule():
    for cls, rules in [
        (CaseConfig, config._CASE_RULES),
        (Constraints, config._CONSTRAINT_RULES),
        (Solver, config._SOLVER_RULES),
    ]:
        fields = {f.name for f in dataclasses.fields(cls)} - set(config._TABLES)
        assert fields == set(rules), cls.__name__


def test_defaults_resolve(tmp_path):
    [case] = load_sweep(sweep(tmp_path, '[[case]]\nname = "a"\n'))
    assert case == CaseConfig(name="a")
    assert (case.stride, case.width, case.step_time) == (0.30, 0.18, 0.8)
    assert (case.n_ctrl, case.n_via, case.n_starts, case.init) == (12, 48, 500, "arc")
    assert case.constraints.friction == 0.6 and case.constraints.knee_range is None
    assert case.solver.dtype == "float64" and case.solver.cost_samples == 401


def test_file_without_cases_is_one_case_named_after_it(tmp_path):
    [case] = load_sweep(sweep(tmp_path, "stride = 0.2\n", name="short-step.toml"))
    assert case.name == "short-step" and case.stride == 0.2


def test_overrides_merge_key_by_key(tmp_path):
    text = """
stride = 0.25
n_starts = 8
[constraints]
friction = 0.5
zmp_margin = 0.01
[solver]
dtype = "float64"

[[case]]
name = "a"

[[case]]
name = "b"
stride = 0.35
[case.constraints]
zmp_margin = 0.03
knee_range = [0.2, 1.5]
[case.solver]
max_outer = 5
"""
    a, b = load_sweep(sweep(tmp_path, text))
    assert (a.name, a.stride, a.n_starts) == ("a", 0.25, 8)
    assert (a.constraints.friction, a.constraints.zmp_margin) == (0.5, 0.01)
    assert a.solver == Solver(dtype="float64")
    assert (b.stride, b.n_starts) == (0.35, 8)
    assert (b.constraints.friction, b.constraints.zmp_margin) == (0.5, 0.03)
    assert b.constraints.knee_range == (0.2, 1.5)
    assert b.solver == Solver(dtype="float64", max_outer=5)
    assert isinstance(b.stride, float) and isinstance(b.solver.max_outer, int)


def test_integers_are_accepted_where_numbers_go(tmp_path):
    [case] = load_sweep(sweep(tmp_path, '[[case]]\nname = "a"\nstep_time = 1\n'))
    assert case.step_time == 1.0 and isinstance(case.step_time, float)


@pytest.mark.parametrize(
    "text, where, key, hint",
    [
        ("strde = 0.3\n", "x.toml: ", "'strde'", "'stride'"),
        ('[[case]]\nname = "fast"\nstrde = 0.3\n', "case 'fast': ", "'strde'", "'stride'"),
        (
            "[constraints]\nfricton = 0.5\n",
            "x.toml: ",
            "'constraints.fricton'",
            "'constraints.friction'",
        ),
        (
            '[[case]]\nname = "fast"\n[case.constraints]\nzmp_margn = 0.01\n',
            "case 'fast': ",
            "'constraints.zmp_margn'",
            "'constraints.zmp_margin'",
        ),
        ("[solver]\ndtyp = 'float64'\n", "x.toml: ", "'solver.dtyp'", "'solver.dtype'"),
        ("[constraint]\nfriction = 0.5\n", "x.toml: ", "'constraint'", "'constraints'"),
        # a key in the wrong table: the usual TOML slip of writing it after a header
        ("friction = 0.5\n", "x.toml: ", "'friction'", "'constraints.friction'"),
        ("[solver]\ntol = 1e-4\nstride = 0.2\n", "x.toml: ", "'solver.stride'", "'stride'"),
    ],
)
def test_unknown_key_is_named_with_a_suggestion(tmp_path, text, where, key, hint):
    message = error(tmp_path, text)
    assert message.startswith(str(tmp_path / "x.toml"))
    assert where in message
    assert f"unknown key {key}" in message
    assert f"did you mean {hint}?" in message


def test_unknown_key_message_matches_the_documented_form(tmp_path):
    path = sweep(tmp_path, '[[case]]\nname = "fast"\nstrde = 0.3\n')
    with pytest.raises(
        ConfigError,
        match=r"^.*x\.toml: case 'fast': unknown key 'strde' "
        r"\(did you mean 'stride'\?\)$",
    ):
        load_sweep(path)


def test_config_error_is_a_value_error():
    assert issubclass(ConfigError, ValueError)


@pytest.mark.parametrize(
    "line, key, says",
    [
        ("stride = -0.1", "stride", ">= 0, got -0.1"),
        ("width = 0", "width", "> 0, got 0"),
        ("step_time = -0.8", "step_time", "must be > 0, got -0.8"),
        ("n_ctrl = 5", "n_ctrl", ">= 6, got 5"),
        ("n_via = 3", "n_via", ">= 4, got 3"),
        ("n_starts = 0", "n_starts", ">= 1, got 0"),
        ("seed = -1", "seed", ">= 0, got -1"),
        ('init = "rrt"', "init", "one of 'line', 'arc', got 'rrt'"),
        ("step_time = nan", "step_time", "finite"),
        ("stride = inf", "stride", "finite"),
        ("[case.constraints]\nknee_range = [1.0, 0.5]", "constraints.knee_range", "lo < hi"),
        ("[case.constraints]\nknee_range = [1.0, 1.0]", "constraints.knee_range", "lo < hi"),
        ("[case.constraints]\nknee_distance = -0.1", "constraints.knee_distance", ">= 0"),
        ("[case.constraints]\nankle_distance = -0.1", "constraints.ankle_distance", ">= 0"),
        ("[case.constraints]\nfloor_clearance = -0.01", "constraints.floor_clearance", ">= 0"),
        ("[case.constraints]\nfloor_ramp = -0.05", "constraints.floor_ramp", ">= 0"),
        ("[case.constraints]\nfootprint_margin = -0.01", "constraints.footprint_margin", ">= 0"),
        ("[case.constraints]\nzmp_margin = -0.02", "constraints.zmp_margin", ">= 0"),
        ("[case.constraints]\nfriction = 0", "constraints.friction", "> 0"),
        ("[case.constraints]\ntorsion_radius = 0", "constraints.torsion_radius", "> 0"),
        ("[case.constraints]\nspeed_scale = 0", "constraints.speed_scale", "> 0"),
        ("[case.constraints]\ntorque_scale = -1", "constraints.torque_scale", "> 0"),
        ("[case.solver]\ncost_samples = 199", "solver.cost_samples", ">= 200, got 199"),
        ('[case.solver]\ndtype = "float16"', "solver.dtype", "'float32', 'float64'"),
        ("[case.solver]\nmax_outer = 0", "solver.max_outer", ">= 1"),
        ("[case.solver]\nmax_inner = 0", "solver.max_inner", ">= 1"),
        ("[case.solver]\ntol = 0", "solver.tol", "> 0"),
        ("[case.solver]\npenalty_init = 0", "solver.penalty_init", "> 0"),
        ("[case.solver]\nmodel_tol = -1e-3", "solver.model_tol", ">= 0"),
        ("[case.solver]\nviolation_decrease = 0", "solver.violation_decrease", "> 0"),
        ("[case.solver]\nviolation_decrease = 1", "solver.violation_decrease", "< 1"),
        ("[case.solver]\nsqp_rounds = -1", "solver.sqp_rounds", ">= 0"),
        ("[case.solver]\nsolve_tol = 0", "solver.solve_tol", "> 0"),
    ],
)
def test_impossible_value_is_named(tmp_path, line, key, says):
    message = error(tmp_path, f'[[case]]\nname = "c"\n{line}\n')
    assert f"case 'c': key '{key}' must be" in message
    assert says in message


def test_impossible_default_is_named_at_the_top_level(tmp_path):
    message = error(tmp_path, 'step_time = -0.8\n[[case]]\nname = "c"\n')
    assert message == f"{tmp_path / 'x.toml'}: key 'step_time' must be > 0, got -0.8"


@pytest.mark.parametrize(
    "line, key, says",
    [
        ('stride = "0.3"', "stride", "a number, got '0.3' (str)"),
        ("stride = true", "stride", "a number, got True (bool)"),
        ("n_starts = true", "n_starts", "an integer, got True (bool)"),
        ("n_starts = 500.0", "n_starts", "an integer, got 500.0"),
        ("periodic = 1", "periodic", "true or false, got 1"),
        ("init = 3", "init", "one of"),
        ("robot = 3", "robot", "a non-empty string"),
        ("[case.constraints]\nknee_range = [1.0]", "constraints.knee_range", "[lo, hi]"),
        ('[case.constraints]\nknee_range = ["a", 1]', "constraints.knee_range", "[lo, hi]"),
        ("constraints = 3", "constraints", "a table"),
    ],
)
def test_wrong_type_is_named(tmp_path, line, key, says):
    message = error(tmp_path, f'[[case]]\nname = "c"\n{line}\n')
    assert f"case 'c': key '{key}' must be" in message
    assert says in message


def test_solve_tol_default_follows_a_tighter_certificate(tmp_path):
    """The solver's own feasibility test is 1e-6 unless the file's tol is tighter; one given
    looser than tol is refused with the key named."""
    assert load_sweep(sweep(tmp_path, "[solver]\ntol = 1e-3\n"))[0].solver.solve_tol == 1e-6
    assert load_sweep(sweep(tmp_path, "[solver]\ntol = 1e-7\n"))[0].solver.solve_tol == 1e-7
    text = "[solver]\ntol = 1e-7\nsolve_tol = 1e-6\n"
    assert "'solver.solve_tol' = 1e-06 is looser than 'solver.tol'" in error(tmp_path, text)


def test_toml_syntax_error_gives_the_line(tmp_path):
    message = error(tmp_path, 'stride = 0.3\nwidth = \n[[case]]\nname = "c"\n')
    assert str(tmp_path / "x.toml") in message
    assert "TOML syntax error" in message and "line 2" in message


def test_missing_file(tmp_path):
    with pytest.raises(ConfigError, match="nope.toml: no such sweep file"):
        load_sweep(tmp_path / "nope.toml")


@pytest.mark.parametrize(
    "text, says",
    [
        ("[[case]]\nstride = 0.3\n", "case #1: missing required key 'name'"),
        ('[[case]]\nname = "a"\n[[case]]\nname = "A"\n', "case #2: key 'name' 'A' is already"),
        ('[[case]]\nname = "../up"\n', "key 'name' must be a safe folder name"),
        ('[[case]]\nname = "two words"\n', "key 'name' must be a safe folder name"),
        ('name = "a"\n', "key 'name' belongs in a [[case]] table"),
        ("case = 3\n", "key 'case' must be one or more [[case]] tables"),
    ],
)
def test_case_names(tmp_path, text, says):
    assert says in error(tmp_path, text)


def test_unsafe_file_stem_without_cases(tmp_path):
    with pytest.raises(ConfigError, match="add a \\[\\[case\\]\\] table with a name"):
        load_sweep(sweep(tmp_path, "stride = 0.3\n", name="my sweep.toml"))


def test_command_line_overrides_every_case(tmp_path):
    path = sweep(tmp_path, 'n_starts = 9\n[[case]]\nname = "a"\n[[case]]\nname = "b"\nseed = 3\n')
    cases = load_sweep(path, starts=4, seed=7)
    assert [(c.n_starts, c.seed) for c in cases] == [(4, 7), (4, 7)]
    assert [c.n_starts for c in load_sweep(path)] == [9, 9]
    with pytest.raises(ConfigError, match="--starts must be >= 1, got 0"):
        load_sweep(path, starts=0)
    with pytest.raises(ConfigError, match="--seed must be an integer"):
        load_sweep(path, seed=1.5)


def test_to_dict_is_json_and_round_trips():
    case = CaseConfig(name="k", constraints=Constraints(knee_range=(0.2, 1.5)))
    d = json.loads(json.dumps(case.to_dict()))
    assert d["constraints"]["knee_range"] == [0.2, 1.5]
    assert d["solver"]["cost_samples"] == 401 and d["stride"] == 0.30
    assert CaseConfig.from_dict(d) == case
    assert CaseConfig.from_dict(CaseConfig(name="k").to_dict()) == CaseConfig(name="k")
    with pytest.raises(ConfigError, match="run.json: case 'k': unknown key 'strde'"):
        CaseConfig.from_dict({"name": "k", "strde": 1.0}, source="run.json")


def test_cases_are_frozen():
    with pytest.raises(dataclasses.FrozenInstanceError):
        CaseConfig(name="a").stride = 1.0


def test_paper_sweep_has_the_papers_numbers():
    [case] = load_sweep(REPO / "sweeps" / "paper.toml")
    assert case.name == "paper" and case.robot == "biped12"
    assert (case.stride, case.width, case.step_time) == (0.30, 0.18, 0.8)
    assert (case.n_ctrl, case.n_via, case.n_starts, case.init) == (12, 48, 500, "arc")
    assert case.periodic and case.seed == 0
    # the file spells out problem.md's constraint values, which are also the code's defaults
    assert case.constraints == Constraints() and case.solver == Solver()
    check_against_robot(case, **BIPED12)


def test_robot_accepts_a_reachable_case():
    check_against_robot(
        CaseConfig(name="a", constraints=Constraints(knee_range=(0.2, 1.5))), **BIPED12
    )


def test_robot_rejects_an_unreachable_stride():
    case = CaseConfig(name="far", stride=2.0)
    with pytest.raises(ConfigError, match=r"^s\.toml: case 'far': key 'stride' = 2\.0 is out of"):
        check_against_robot(case, **BIPED12, path="s.toml")
    # the bound is 2 * reach + 2 * hip half width: just inside passes
    reach = 2 * 0.90 + 2 * 0.09
    check_against_robot(
        CaseConfig(name="edge", stride=math.sqrt(reach**2 - 0.18**2) - 1e-6), **BIPED12
    )


def test_robot_rejects_overlapping_feet():
    with pytest.raises(ConfigError, match="case 'narrow': key 'width' must be > 2 \\* sole"):
        check_against_robot(CaseConfig(name="narrow", width=0.09), **BIPED12)


def test_robot_rejects_an_empty_zmp_rectangle():
    case = CaseConfig(name="z", constraints=Constraints(zmp_margin=0.05))
    with pytest.raises(ConfigError, match="key 'constraints.zmp_margin' must be <"):
        check_against_robot(case, **BIPED12)


@pytest.mark.parametrize("knee_range", [(-0.1, 1.0), (0.5, 2.5)])
def test_robot_rejects_a_contradictory_knee_range(knee_range):
    case = CaseConfig(name="k", constraints=Constraints(knee_range=knee_range))
    with pytest.raises(ConfigError, match="key 'constraints.knee_range' .* contradicts"):
        check_against_robot(case, **BIPED12)


def test_grid_expands_to_named_cases(tmp_path):
    from jaxwalk.config import load_study

    p = tmp_path / "g.toml"
    p.write_text(
        'n_starts = 4\n[study]\nkind = "np_study"\n'
        '[grid]\nname = "np{n_ctrl:02d}_s{seed}"\nn_ctrl = [6, 8]\nseed = [0, 1, 2]\n'
    )
    cases = load_sweep(p)
    assert [c.name for c in cases] == [f"np{n:02d}_s{s}" for n in (6, 8) for s in (0, 1, 2)]
    assert all(c.n_starts == 4 for c in cases)
    assert load_study(p) == "np_study"


@pytest.mark.parametrize(
    "grid, message",
    [
        ("[grid]\nstride = [0.1]\n", "needs key 'name'"),
        ('[grid]\nname = "a{stride}"\nfriction = [0.5]\n', "cannot be varied"),
        ('[grid]\nname = "a{stride}"\nstride = []\n', "non-empty list"),
        ('[grid]\nname = "a{step_time}"\nstride = [0.1]\n', "not a format string"),
        ('[grid]\nname = "a{n_ctrl}"\nn_ctrl = [4]\n', "grid.n_ctrl"),
        ('[grid]\nname = "a"\nstride = [0.1, 0.2]\n', "already used"),
        ('[study]\nkind = "nope"\n', "study.kind"),
    ],
)
def test_bad_grid_or_study_names_the_key(tmp_path, grid, message):
    p = tmp_path / "bad.toml"
    p.write_text(grid)
    with pytest.raises(ConfigError, match=message) as e:
        load_sweep(p)
    assert str(p) in str(e.value)
