"""The typed records (run.json, sweep.json, sim.json, baseline.json) and reading a case folder."""

import json
from pathlib import Path

import numpy as np
import pytest
from fakes import run_record, sim_record

from jaxwalk import io, records

RESULTS = Path(__file__).resolve().parents[1] / "results"


def complete_case(folder, run=None):
    io.write_npz(folder / "solutions.npz", cost=np.ones(2))
    best = {k: np.zeros(3) for k in io.BEST_KEYS}  # every key results.md promises
    io.write_npz(folder / "best.npz", **{**best, "t": np.linspace(0, 1, 3)})
    records.write_run(folder, run or run_record(summary={"n_converged": 2}))
    return folder


def test_case_complete(tmp_path):
    assert not records.case_complete(tmp_path / "missing")
    assert not records.case_complete(tmp_path)
    io.write_npz(tmp_path / "solutions.npz", cost=np.ones(2))
    io.write_npz(tmp_path / "best.npz", t=np.linspace(0, 1, 3))
    assert not records.case_complete(tmp_path)  # run.json, written last, is missing
    (tmp_path / "run.json").write_text('{"config": {}')
    assert not records.case_complete(tmp_path)  # does not parse
    io.write_json(tmp_path / "run.json", {"config": {}})
    assert not records.case_complete(tmp_path)  # no summary
    complete_case(tmp_path)
    assert records.case_complete(tmp_path)
    (tmp_path / "best.npz").unlink()
    assert not records.case_complete(tmp_path)


def test_read_case(tmp_path):
    case = records.read_case(complete_case(tmp_path))
    assert case["dir"] == tmp_path
    assert case["run"]["summary"]["n_converged"] == 2
    assert case["solutions"]["cost"].tolist() == [1.0, 1.0]
    assert case["best"]["t"].shape == (3,)


@pytest.mark.parametrize("missing", io.CASE_FILES)
def test_read_case_names_the_missing_file(tmp_path, missing):
    (complete_case(tmp_path) / missing).unlink()
    with pytest.raises(FileNotFoundError, match=f"lacks {missing}"):
        records.read_case(tmp_path)


def test_read_case_names_a_missing_key(tmp_path):
    best = io.read_npz(complete_case(tmp_path) / "best.npz")
    del best["wrench"]
    io.write_npz(tmp_path / "best.npz", **best)
    with pytest.raises(io.InputError, match=r"best\.npz: lacks key 'wrench'"):
        records.read_case(tmp_path)


def test_read_case_names_a_corrupt_file(tmp_path):
    (complete_case(tmp_path) / "best.npz").write_bytes(b"not a zip")
    with pytest.raises(ValueError, match="best.npz"):
        records.read_case(tmp_path)


def edit(doc, dotted, value):
    """doc with the value at a.b.c replaced (or deleted where value is ...)."""
    doc = json.loads(json.dumps(doc))
    *path, last = dotted.split(".")
    d = doc
    for k in path:
        d = d[k]
    if value is ...:
        del d[last]
    else:
        d[last] = value
    return doc


@pytest.mark.parametrize(
    "dotted, value, message",
    [
        ("summary.best_cost", "6.3 J", "key 'summary.best_cost': expected a number or null"),
        ("summary.n_converged", 2.5, "key 'summary.n_converged': expected an integer"),
        ("summary.n_converged", True, "key 'summary.n_converged': expected an integer"),
        ("timing.iterations.outer", ..., "lacks key 'timing.iterations.outer'"),
        ("robot.leg_joints", "left_hip", "key 'robot.leg_joints': expected a list"),
        ("robot.leg_joints", [1, 2], r"key 'robot.leg_joints\[0\]': expected a string"),
        ("config.stride", None, "key 'config.stride': expected a number"),
        ("config", ..., "lacks key 'config'"),
    ],
)
def test_a_bad_run_json_is_named_by_file_and_key(tmp_path, dotted, value, message):
    io.write_json(tmp_path / "run.json", edit(run_record(), dotted, value))
    with pytest.raises(io.InputError, match=f"^{tmp_path / 'run.json'}: {message}"):
        records.read_run(tmp_path)


def test_extra_keys_are_kept(tmp_path):
    """results.md: add fields freely, never rename."""
    records.write_run(tmp_path, run_record(summary={"mine": [1, 2]}, notes="x"))
    run = records.read_run(tmp_path)
    assert run["summary"]["mine"] == [1, 2] and run["notes"] == "x"


def test_a_record_that_a_reader_would_reject_is_never_written(tmp_path):
    with pytest.raises(TypeError, match="summary.n_converged"):
        records.write_run(tmp_path, edit(run_record(), "summary.n_converged", "two"))
    with pytest.raises(TypeError, match="cases"):
        records.write_sweep(tmp_path, {"config_path": None, "study": None, "cases": "a"})
    with pytest.raises(TypeError, match="fell"):
        records.write_sim(tmp_path, sim_record(fell="no"))
    assert list(tmp_path.iterdir()) == []


def test_written_records_read_back_equal(tmp_path):
    run = run_record(summary={"n_converged": 3, "best_cost": float(np.float32(6.3))})
    records.write_run(tmp_path, run)
    assert records.read_run(tmp_path) == run
    sweep = {"config_path": "sweeps/x.toml", "study": "np_study", "cases": ["a", "b"]}
    records.write_sweep(tmp_path, sweep)
    assert records.read_sweep(tmp_path) == sweep
    sim = sim_record(executed_cost_per_step=np.full(10, 6.0))  # arrays are written as lists
    records.write_sim(tmp_path, sim)
    assert records.read_sim(tmp_path)["executed_cost_per_step"] == [6.0] * 10


def test_a_non_object_names_the_file(tmp_path):
    (tmp_path / "sim.json").write_text("[1, 2]")
    with pytest.raises(io.InputError, match=r"sim\.json: expected a JSON object"):
        records.read_sim(tmp_path)


@pytest.mark.parametrize(
    "name, reader",
    [
        ("run.json", records.read_run),
        ("sweep.json", records.read_sweep),
        ("sim.json", records.read_sim),
        ("baseline.json", records.read_baseline),
        ("walk.json", records.read_walk),
    ],
)
def test_every_committed_record_is_read_by_its_schema(name, reader):
    """The files in results/ were written by earlier commits: the schema reads them all."""
    found = sorted(RESULTS.rglob(name))
    assert found, f"no {name} under results/"
    for path in found:
        reader(path.parent)


# one start of each kind: certified, failed, out of linearisations, out of multiplier updates,
# stalled before both (no step left)
STOPS = {
    "stopped_on_test": np.array([True, False, False, False, False]),
    "failed": np.array([False, True, False, False, False]),
    "evaluations": np.array([300, 5, 1000, 700, 400]),
    "outer": np.array([20, 1, 30, 60, 250]),
}


def test_stop_counts_tell_a_stall_from_a_budget():
    al = {"max_evals": 1000, "max_outer": 60, "sqp_rounds": 0}
    sqp = {**al, "sqp_rounds": 2}  # no max_outer under SQP steps: start 3 stalled
    assert records.stop_counts(STOPS, al) == {
        "n_stopped_on_test": 1,
        "n_stopped_on_budget": 3,  # under the AL start 4 (250 updates) ran past max_outer
        "n_stalled": 0,
        "n_failed": 1,
    }
    assert records.stop_counts(STOPS, sqp) == {
        "n_stopped_on_test": 1,
        "n_stopped_on_budget": 1,
        "n_stalled": 2,
        "n_failed": 1,
    }
