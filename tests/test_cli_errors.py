"""Bad input to every command: one line on stderr naming the file (or option) and what is wrong,
exit status 2, no traceback, and nothing written into the folders it was given.

Each case runs the command in this process (`cli.main`), so an uncaught exception fails the
test outright; the messages are matched on what a user needs to find the problem: the file's
path and the offending key or option."""

import json
import os
import shutil
from pathlib import Path

import numpy as np
import pytest
from fakes import run_record

from jaxwalk import cli, io, records
from jaxwalk.robot import ASSETS

DATA = Path(__file__).parent / "data"
SWEEP = (Path(__file__).parent.parent / "sweeps" / "paper.toml").read_text()


def write_case(folder: Path) -> Path:
    """A complete case folder (results.md layout) from the walkable step in tests/data."""
    best = io.read_npz(DATA / "walkable_step.npz")
    io.write_npz(folder / "best.npz", **best)
    io.write_npz(
        folder / "solutions.npz",
        ctrl=best["ctrl"][None],
        cost=np.array([float(best["cost"])]),
        converged=np.array([True]),
    )
    run = run_record(
        config={"name": folder.name, "n_starts": 1},
        summary={"n_converged": 1, "best_cost": float(best["cost"])},
    )
    records.write_run(folder, run)
    return folder


def files_of(folder: Path) -> dict:
    return {p.name: p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def run(capsys, *argv) -> str:
    """The command's one-line error; asserts status 2 and a single line on stderr."""
    rc = cli.main([str(a) for a in argv])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2, err
    assert len(err) == 1 and err[0].startswith(f"jaxwalk {argv[0]}: "), err
    return err[0]


@pytest.fixture
def case(tmp_path):
    return write_case(tmp_path / "sweep" / "paper")


def robot_spec(tmp_path, edit) -> Path:
    """A copy of biped12's spec folder with robot.toml edited; the path of robot.toml."""
    folder = tmp_path / "robot"
    shutil.copytree(ASSETS / "biped12", folder)
    spec = folder / "robot.toml"
    spec.write_text(edit(spec.read_text()))
    return spec


def sweep_file(tmp_path, text: str) -> Path:
    path = tmp_path / "sweep.toml"
    path.write_text(text)
    return path


# --- case folders: report, verify, simulate, baseline ------------------------------------------

CORRUPT = {
    "random solutions.npz": ("solutions.npz", lambda b: os.urandom(4000), "not a readable .npz"),
    "truncated solutions.npz": ("solutions.npz", lambda b: b[: len(b) // 2], "not a readable"),
    "truncated run.json": ("run.json", lambda b: b[:40], "not valid JSON"),
    "random best.npz": ("best.npz", lambda b: os.urandom(4000), "not a readable .npz"),
    "empty best.npz": ("best.npz", lambda b: b"", "empty"),
    "run.json a list": ("run.json", lambda b: b"[1, 2]", "expected a JSON object"),
}


@pytest.mark.parametrize(
    "command, what",
    [
        (command, what)
        for command in ("report", "verify", "simulate")
        for what in CORRUPT
        # verify and simulate read run.json and best.npz only
        if command == "report" or CORRUPT[what][0] != "solutions.npz"
    ],
)
def test_a_corrupt_case_file_is_named_and_nothing_is_written(capsys, case, command, what):
    name, damage, message = CORRUPT[what]
    path = case / name
    path.write_bytes(damage(path.read_bytes()))
    before = files_of(case)
    line = run(capsys, command, case, *(["--trials", "0"] if command == "simulate" else []))
    assert str(path) in line and message in line
    assert files_of(case) == before


@pytest.mark.parametrize("command", ["verify", "simulate", "baseline"])
def test_a_best_npz_without_qpos_is_named_with_the_key(capsys, case, command):
    best = io.read_npz(case / "best.npz")
    del best["qpos"]
    io.write_npz(case / "best.npz", **best)
    line = run(capsys, command, case, *(["--trials", "0"] if command != "verify" else []))
    assert f"{case / 'best.npz'}: lacks key 'qpos'" in line


@pytest.mark.parametrize("command", ["simulate", "baseline", "report"])
def test_a_run_json_without_config_is_named(capsys, case, command):
    io.write_json(case / "run.json", {"summary": {"n_converged": 1}})
    line = run(capsys, command, case, *(["--trials", "0"] if command != "report" else []))
    assert str(case / "run.json") in line and "config" in line


def test_a_run_json_with_a_bad_config_value_names_the_key(capsys, case):
    doc = io.read_json(case / "run.json")
    doc["config"]["stride"] = "far"
    io.write_json(case / "run.json", doc)
    line = run(capsys, "baseline", case, "--trials", "0")
    assert str(case / "run.json") in line and "key 'config.stride': expected a number" in line


@pytest.mark.parametrize("command", ["report", "verify", "simulate", "baseline"])
def test_a_missing_folder_is_named(capsys, tmp_path, command):
    line = run(capsys, command, tmp_path / "nope")
    assert f"{tmp_path / 'nope'}: no such" in line


@pytest.mark.parametrize("command", ["report", "verify", "simulate"])
def test_an_empty_folder_or_a_file_is_not_a_case(capsys, tmp_path, command):
    (tmp_path / "empty").mkdir()
    assert str(tmp_path / "empty") in run(capsys, command, tmp_path / "empty")
    (tmp_path / "afile").write_text("x")
    assert f"{tmp_path / 'afile'}: is a file" in run(capsys, command, tmp_path / "afile")


@pytest.mark.parametrize(
    "options, message",
    [
        (["--steps", "0"], "--steps must be >= 1, got 0"),
        (["--trials", "-1"], "--trials must be >= 0, got -1"),
        (["--z-c", "-0.5"], "--z-c must be a COM height > 0 m, got -0.5"),
        (["--k-p", "-1"], "--k-p must be a gain >= 0, got -1.0"),
        (["--servo-kd", "nan"], "--servo-kd must be a gain >= 0, got nan"),
        (["--zmp-blend", "-0.01"], "--zmp-blend must be a duration >= 0 s, got -0.01"),
    ],
)
def test_simulation_options_are_checked_first(capsys, case, options, message):
    command = "baseline" if "--z-c" in options else "simulate"
    assert message in run(capsys, command, case, *options)


@pytest.mark.parametrize(
    "options, message",
    [
        ([], "stabiliser needs --case CASE_DIR"),
        (["--case", "NOWHERE"], "NOWHERE: no such case folder"),
        (["--case", "CASE", "--k-c", "2,x"], "--k-c: not a comma-separated list of numbers"),
        (["--case", "CASE", "--k-p", "-1"], "--k-p: gains must be >= 0"),
        (["--case", "CASE", "--trials", "-2"], "--trials must be >= 0, got -2"),
        (["--case", "CASE", "--footstep-correction", "yes"], "--footstep-correction: expected on"),
        (["--case", "CASE", "--zmp-blend", "0.03,-1"], "--zmp-blend: gains must be >= 0"),
    ],
)
def test_bench_stabiliser_options_are_checked_first(capsys, case, tmp_path, options, message):
    options = [str(case) if o == "CASE" else str(tmp_path / o) if o == "NOWHERE" else o
               for o in options]  # fmt: skip
    out = tmp_path / "bench"
    assert message in run(capsys, "bench", "stabiliser", *options, "--out", out)
    assert not out.exists()


@pytest.mark.parametrize("command", ["simulate", "baseline"])
def test_an_out_that_is_a_file_is_refused_before_walking(capsys, case, tmp_path, command):
    (tmp_path / "afile").write_text("x")
    line = run(capsys, command, case, "--trials", "0", "--out", tmp_path / "afile")
    assert f"{tmp_path / 'afile'}: is a file, not an output folder" in line
    assert (tmp_path / "afile").read_text() == "x"


# --- robot specs: check ---------------------------------------------------------------------


@pytest.mark.parametrize(
    "edit, message",
    [
        (lambda t: t.replace('"left_knee"', '"left_kne"', 1), "joint 'left_kne'"),
        (lambda t: t.replace("biped12.xml", "nothere.xml"), "key 'mjcf'"),
        (lambda t: t + "\n[[[", "TOML syntax error"),
        (lambda t: t.replace("speed_limit = [3.14", "speed_limit = [-3.14", 1), "speed_limit"),
        (
            lambda t: t.replace(
                "speed_limit = [3.14, 2.0, 2.0, 2.0, 2.0, 2.0]", "speed_limit = [3.14]"
            ),
            "speed_limit",
        ),
    ],
    ids=["misspelt joint", "missing mjcf", "not toml", "negative speed", "short list"],
)
def test_check_names_the_spec_and_the_key(capsys, tmp_path, edit, message):
    spec = robot_spec(tmp_path, edit)
    line = run(capsys, "check", "--robot", spec)
    assert str(spec.parent) in line and message in line


def test_check_names_an_mjcf_that_is_not_xml(capsys, tmp_path):
    spec = robot_spec(tmp_path, lambda t: t)
    (spec.parent / "biped12.xml").write_text("<mujoco><worldbody><body")
    line = run(capsys, "check", "--robot", spec)
    assert f"{spec.parent / 'biped12.xml'}: MuJoCo could not load it" in line


def test_check_names_an_unknown_robot(capsys):
    assert "robot 'nosuchrobot'" in run(capsys, "check", "--robot", "nosuchrobot")


# --- sweep files: sweep ---------------------------------------------------------------------


@pytest.mark.parametrize(
    "edit, message",
    [
        (
            lambda t: t.replace("n_starts = 500", "n_starts = 4\nwarm_starts = 100"),
            "key 'warm_starts' = 100 is more than its n_starts = 4",
        ),
        (lambda t: t.replace("n_via = 48", "n_via = 3"), "key 'n_via' must be >= 4"),
        (lambda t: t.replace("n_via = 48", "n_vias = 48"), "did you mean 'n_via'"),
        (lambda t: t.replace('robot = "biped12"', 'robot = "nosuchrobot"'), "robot 'nosuchrobot'"),
    ],
    ids=["warm > starts", "n_via 3", "unknown key", "unknown robot"],
)
def test_sweep_names_the_file_and_key(capsys, tmp_path, edit, message):
    path = sweep_file(tmp_path, edit(SWEEP))
    assert message in run(capsys, "sweep", path, "--out", tmp_path / "out")
    assert not (tmp_path / "out").exists()


def test_sweep_refuses_starts_that_cannot_fit_in_memory(capsys, tmp_path):
    path = sweep_file(tmp_path, SWEEP.replace("n_starts = 500", "n_starts = 10000000"))
    line = run(capsys, "sweep", path, "--out", tmp_path / "out")
    assert f"{path}: case 'paper': key 'n_starts' = 10000000 needs at least" in line
    assert "GiB" in line and "use at most" in line
    assert not (tmp_path / "out").exists()


def test_sweep_checks_every_case_against_its_robot_before_the_first_compiles(capsys, tmp_path):
    # The second case is out of the legs' reach: only its robot says so, and the first case's
    # search must not have started (no folder, no sweep.json).
    path = sweep_file(tmp_path, SWEEP + '\n[[case]]\nname = "far"\nstride = 3.0\n')
    line = run(capsys, "sweep", path, "--out", tmp_path / "out")
    assert f"{path}: case 'far': key 'stride'" in line and "reach" in line
    assert not (tmp_path / "out").exists()


def test_sweep_out_that_is_a_file_is_refused(capsys, tmp_path):
    (tmp_path / "afile").write_text("x")
    line = run(capsys, "sweep", sweep_file(tmp_path, SWEEP), "--out", tmp_path / "afile")
    assert f"{tmp_path / 'afile'}: is a file, not an output folder" in line


@pytest.mark.parametrize(
    "options, message",
    [
        (["--pool", "0"], "--pool must be >= 1, got 0"),
        (["--coordinator", "127.0.0.1:1234"], "--coordinator, --num-processes and --process-id go"),
        (["--num-processes", "2", "--process-id", "0"], "go together"),
        (
            ["--coordinator", "127.0.0.1:1234", "--num-processes", "2", "--process-id", "2"],
            "--process-id: 2 is not in 0 ... --num-processes - 1",
        ),
        (["--num-processes", "0"], "--num-processes must be >= 1, got 0"),
    ],
    ids=["pool 0", "coordinator alone", "no coordinator", "id out of range", "no processes"],
)
def test_sweep_process_options_are_checked_before_anything_runs(capsys, tmp_path, options, message):
    line = run(capsys, "sweep", sweep_file(tmp_path, SWEEP), "--out", tmp_path / "out", *options)
    assert message in line
    assert not (tmp_path / "out").exists()


# --- bench ------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "options, message",
    [
        (["search", "--pool", "0"], "--pool must be >= 1, got 0"),
        (["search", "--pool", "8,16,0"], "--pool must be >= 1, got 0"),
        (["search", "--pool", "8,x"], "--pool: expected lanes or a comma-separated list"),
        (["search", "--starts", "0"], "--starts must be >= 1, got 0"),
        (["dynamics", "--repeats", "0"], "--repeats must be >= 1, got 0"),
        (["peers", "--solvers", "jaxwalk,foo"], "unknown solver 'foo'"),
        (["peers", "--max-time", "0"], "--max-time must be > 0 s"),
        (["peers", "--jobs", "0"], "--jobs must be >= 1, got 0"),
        (["peers", "--ipopt-option", "tol"], "--ipopt-option: expected NAME=VALUE, got 'tol'"),
        (["peers", "--ipopt-option", "tol="], "--ipopt-option: expected NAME=VALUE"),
        (["peers", "--solvers", "ipopt-from-jaxwalk"], "jaxwalk_0.npz: missing; --solvers"),
        (["peers", "--start-index", "3-x"], "--start-index: expected indices and ranges"),
        (["peers", "--start-index", "-2"], "--start-index: expected indices and ranges"),
        (["peers", "--start-index", "4", "--starts", "2"], "--start-index and --starts: give one"),
        (["search", "--start-index", "4"], "--start-index is for peers and tighten"),
        (["tighten", "--start-index", "4"], "tighten needs --against SOLUTIONS_NPZ and"),
        (["tighten", "--against", "x.npz"], "tighten needs --against SOLUTIONS_NPZ and"),
        (["search", "--tol", "0"], "--tol must be > 0, got 0.0"),
        (
            ["peers", "--start-index", "2-3,7", "--solvers", "jaxwalk-from-slsqp"],
            "slsqp_2.npz: missing; --solvers",
        ),
        (["search", "--config", "nothere.toml"], "nothere.toml: no such sweep file"),
        (["search", "--against", "nothere.npz"], "nothere.npz: missing"),
        (["devices", "--devices", "1,0"], "--devices: expected device counts >= 1"),
        (["devices", "--devices", "one"], "--devices: expected device counts >= 1"),
        (["devices", "--config", "nothere.toml"], "nothere.toml: no such sweep file"),
        (["search", "--model-tol", "-1"], "--model-tol: expected values >= 0"),
        (["search", "--model-tol", "0,1e-3"], "--model-tol: search takes one value"),
        (["newton", "--model-tol", "0,x"], "--model-tol: expected values >= 0"),
        (["newton", "--model-tol", "0,inf"], "--model-tol: expected values >= 0"),
    ],
)
def test_bench_options_are_checked_before_anything_runs(capsys, tmp_path, options, message):
    out = tmp_path / "bench"
    assert message in run(capsys, "bench", *options, "--out", out)
    assert not out.exists()


def test_start_index_lists_are_read_as_indices_and_inclusive_ranges():
    from jaxwalk.bench import _ranges
    from jaxwalk.cli import _start_index

    assert _start_index("126, 0-2,7,1") == [0, 1, 2, 7, 126] and _start_index(None) is None
    assert _ranges([0, 1, 2, 7, 126, 127]) == "0-2, 7, 126-127"


def test_ipopt_options_are_read_as_ipopt_reads_them():
    from jaxwalk.cli import _ipopt_options

    got = _ipopt_options(["limited_memory_max_history=100", "tol = 1e-6", "mu_strategy=adaptive"])
    assert got == {"limited_memory_max_history": 100, "tol": 1e-6, "mu_strategy": "adaptive"}
    assert type(got["limited_memory_max_history"]) is int and _ipopt_options(None) == {}


def test_bench_against_needs_the_saved_keys(capsys, tmp_path):
    io.write_npz(tmp_path / "other.npz", cost=np.zeros(3))
    line = run(capsys, "bench", "search", "--against", tmp_path / "other.npz")
    assert f"{tmp_path / 'other.npz'}: lacks key 'converged'" in line


def test_read_json_and_npz_name_the_file(tmp_path):
    (tmp_path / "a.json").write_text(json.dumps({"x": 1}))
    with pytest.raises(io.InputError, match=r"a.json: lacks key 'y'"):
        io.read_json(tmp_path / "a.json", ("y",))
    with pytest.raises(io.MissingInput, match=r"b.npz: missing"):
        io.read_npz(tmp_path / "b.npz")
    np.save(tmp_path / "c.npy", np.zeros(3))
    with pytest.raises(io.InputError, match=r"c.npy: a single .npy array"):
        io.read_npz(tmp_path / "c.npy")


def test_simulate_start_out_of_range_is_refused(capsys, case):
    line = run(capsys, "simulate", case, "--start", "5", "--trials", "0")
    assert "--start must be in 0 .. 0" in line and not (case / "start_5").exists()


def test_simulate_another_start_walks_its_own_control_points(case):
    """--start N rebuilds the step from solutions.npz's control points (here the best's own, so
    the planned cost must come back) and writes into a folder of its own."""
    assert cli.main(["simulate", str(case), "--start", "0", "--steps", "1", "--trials", "0"]) in (
        0,
        1,
    )
    doc = io.read_json(case / "start_0" / "sim.json")
    best = io.read_npz(case / "best.npz")
    assert doc["start"] == 0 and doc["steps_completed"] >= 0
    assert doc["planned_cost"] == pytest.approx(float(best["cost"]), rel=1e-9)
    assert not (case / "sim.json").exists()  # the best step's own results are left alone
