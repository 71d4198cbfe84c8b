"""A sweep killed mid-way resumes: finished cases are kept as they are, the rest is completed;
and the same case and seed give bit-identical files in another process, whatever lanes of
the pool they are solved in, and (-m slow) on two devices or in two processes.

Runs the real CLI in a child process on a small 3-case sweep (seeds 3, 1 and 3 again of
`test_search`'s SMALL case), whose cases share one pool of 4 lanes, SMALL's own: kill -9 once
the first case's run.json is written, then rerun to completion. Both children use the
session's persistent compilation cache (conftest) and SMALL's stored programs, so they compile
nothing. The third case, made by the rerun in lanes that seed1's starts had used first,
repeats the first, made by the killed process: the same bytes.

Slow (-m slow): the sweep again on two forced host devices (2 lanes each), and in two processes
of two devices each, byte for byte the same. Those children compile every program afresh (the
device count is an XLA flag, part of every program's cache key): about 7 minutes here.
"""

import dataclasses
import os
import signal
import socket
import subprocess
import sys
import time

import jax
import pytest
from test_search import SMALL  # tests/ is on sys.path

from jaxwalk import io, records
from jaxwalk.config import load_sweep

SWEEP = f"""\
robot = "biped12"
n_ctrl = {SMALL.n_ctrl}
n_via = {SMALL.n_via}
n_starts = {SMALL.n_starts}
init = "{SMALL.init}"

[solver]
max_evals = {SMALL.solver.max_evals}
cost_samples = {SMALL.solver.cost_samples}
penalty_init = {SMALL.solver.penalty_init}

[[case]]
name = "seed0"
seed = {SMALL.seed}

[[case]]
name = "seed1"
seed = 1

[[case]]
name = "again"
seed = {SMALL.seed}
"""
CASES = ["seed0", "seed1", "again"]  # one layout: one pool, one program (persistent cache)
TIMEOUT = 1800.0  # s, per run: only a hang should reach it (beside other jobs 600 s did)


def sweep_cmd(toml, out):
    return [sys.executable, "-m", "jaxwalk.cli", "sweep", str(toml), "--out", str(out)]


def child_env(**more):
    return {
        **os.environ,
        "XLA_FLAGS": os.environ["XLA_FLAGS"],  # conftest's: jaxwalk's flags and the user's
        "JAXWALK_CACHE": jax.config.jax_compilation_cache_dir,  # the session's (conftest)
        "PYTHONUNBUFFERED": "1",  # the log shows each stage as it happens
        **more,
    }


def two_devices():
    """The environment of a child process with two (forced) host devices."""
    flags = os.environ["XLA_FLAGS"] + " --xla_force_host_platform_device_count=2"
    return child_env(XLA_FLAGS=flags)


@pytest.fixture(scope="module")
def resumed(tmp_path_factory):
    """The sweep killed once its first case is written, and rerun to completion, both in SMALL's
    pool of 4 lanes: (folder, the first run's run.json times, the rerun's stdout)."""
    tmp_path = tmp_path_factory.mktemp("resume")
    toml, out = tmp_path / "tiny.toml", tmp_path / "out"
    toml.write_text(SWEEP)
    for case in load_sweep(toml):  # SMALL's programs: the same case but for name and seed
        assert dataclasses.replace(case, name=SMALL.name, seed=SMALL.seed) == SMALL
    env = child_env()
    log = tmp_path / "first.log"
    with open(log, "wb") as f:
        child = subprocess.Popen(
            [*sweep_cmd(toml, out), "--pool", "4"], stdout=f, stderr=subprocess.STDOUT,
            env=env, cwd=tmp_path,
        )  # fmt: skip
        try:
            deadline = time.monotonic() + TIMEOUT
            first = out / CASES[0] / "run.json"
            while not first.exists():
                assert child.poll() is None, f"sweep exited early:\n{log.read_text()}"
                assert time.monotonic() < deadline, "no case finished in time"
                time.sleep(0.05)
            child.send_signal(signal.SIGKILL)  # at once: before the next case is written
        finally:
            if child.poll() is None:
                child.kill()
            child.wait()
    before = {
        name: (out / name / "run.json").stat().st_mtime_ns
        for name in CASES
        if (out / name / "run.json").exists()
    }
    assert CASES[0] in before
    assert len(before) < len(CASES), "the sweep finished before it was killed: nothing to test"
    assert "wall_s" not in io.read_json(out / "sweep.json")  # written when a sweep ends

    rerun = subprocess.run(
        [*sweep_cmd(toml, out), "--pool", "4"], capture_output=True, text=True,
        env=env, cwd=tmp_path, timeout=TIMEOUT,
    )  # fmt: skip
    assert rerun.returncode == 0, rerun.stdout + rerun.stderr
    return out, before, rerun.stdout


def test_killed_sweep_resumes(resumed):
    out, before, stdout = resumed
    assert all(records.case_complete(out / name) for name in CASES)
    # a case killed between run.json and its report gets its report on the rerun
    assert all((out / name / "summary.md").is_file() for name in CASES)
    assert all(name in (out / "summary.md").read_text() for name in CASES)  # the sweep's table
    for name, mtime in before.items():
        assert (out / name / "run.json").stat().st_mtime_ns == mtime, f"{name} was rewritten"
        said = [line for line in stdout.splitlines() if line.startswith(f"case {name}:")]
        assert said and said[0].endswith("skipped"), stdout
    assert "again" not in before  # made by the rerun, from the same case and seed as seed0
    # ... in another process, in lanes that seed1's starts had used first
    assert "solving in 4 lanes (1 device)" in stdout, stdout
    assert "(stored programs so far: 0 traced, " in stdout, stdout  # nothing traced anew
    assert_same_case(out / "seed0", out / "again")
    first, again = (io.read_json(out / n / "run.json")["summary"] for n in ("seed0", "again"))
    assert first == again
    # the rerun's own wall time, which its cases' (overlapping, in one pool) do not add up to
    walls = [io.read_json(out / n / "run.json")["timing"]["wall_s"] for n in before.keys() ^ CASES]
    assert 0 < max(walls) <= io.read_json(out / "sweep.json")["wall_s"]


def test_a_complete_sweep_run_again_solves_nothing_and_keeps_its_wall_time(resumed):
    out, _, _ = resumed
    toml = out.parent / "tiny.toml"
    sweep = io.read_json(out / "sweep.json")
    runs = {n: (out / n / "run.json").stat().st_mtime_ns for n in CASES}
    again = subprocess.run(
        [*sweep_cmd(toml, out), "--pool", "4"], capture_output=True, text=True,
        env=child_env(), cwd=out.parent, timeout=TIMEOUT,
    )  # fmt: skip
    assert again.returncode == 0, again.stdout + again.stderr
    assert all(f"case {n}: complete in" in again.stdout for n in CASES), again.stdout
    assert "compiled" not in again.stdout
    assert io.read_json(out / "sweep.json") == sweep  # the wall time of the run that solved
    assert {n: (out / n / "run.json").stat().st_mtime_ns for n in CASES} == runs


def assert_same_case(made, remade):
    """The saved starts and best step, byte for byte."""
    for name in ("solutions.npz", "best.npz"):
        a, b = io.read_npz(made / name), io.read_npz(remade / name)
        assert a.keys() == b.keys()
        for key in a:
            assert a[key].tobytes() == b[key].tobytes(), f"{remade / name}: {key} differs"


@pytest.mark.slow
def test_two_devices_write_the_files_of_one(resumed, tmp_path):
    """The same sweep on two forced host devices of 2 lanes each (4 lanes, as in `resumed`):
    every case's files byte for byte those of the one-device run."""
    reference, _, _ = resumed
    toml, out = tmp_path / "tiny.toml", tmp_path / "out"
    toml.write_text(SWEEP)
    run = subprocess.run(
        [*sweep_cmd(toml, out), "--pool", "2"], capture_output=True, text=True,
        env=two_devices(), cwd=tmp_path, timeout=TIMEOUT,
    )  # fmt: skip
    assert run.returncode == 0, run.stdout + run.stderr
    assert "solving in 4 lanes (2 devices)" in run.stdout, run.stdout
    for name in CASES:
        assert_same_case(reference / name, out / name)
        got, ref = (io.read_json(d / name / "run.json")["summary"] for d in (out, reference))
        machine, ref_machine = got.pop("versions")["machine"], ref.pop("versions")["machine"]
        assert (len(ref_machine["devices"]), len(machine["devices"])) == (1, 2)
        unlike = {"devices": None, "xla_flags": None}  # 2 devices, forced by a flag
        assert {**machine, **unlike} == {**ref_machine, **unlike}
        assert got == ref


# Slow: only process 0 writes jax's persistent compilation cache, so process 1 compiles its
# programs on every run (about 3 minutes here); run with -m slow.
@pytest.mark.slow
def test_two_processes_write_the_files_of_one(resumed, tmp_path):
    """The same sweep run in two processes of two devices each on 127.0.0.1 (jax.distributed;
    pools of 4 lanes per device, 16 lanes, again's on process 1). Every case's files are byte
    for byte those of the `resumed` folder, written once, by process 0. (The lane book of two
    processes is also tested without jax.distributed, in test_search.)"""
    reference, _, _ = resumed
    toml, out = tmp_path / "tiny.toml", tmp_path / "out"
    toml.write_text(SWEEP)
    env, processes = two_devices(), 2
    with socket.socket() as s:  # a free port for the coordinator
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    cmd = [*sweep_cmd(toml, out), "--pool", "4", "--coordinator", f"127.0.0.1:{port}"]
    cmd += ["--num-processes", str(processes)]
    logs = [tmp_path / f"process{i}.log" for i in range(processes)]
    children = []
    try:
        for i, log in enumerate(logs):
            with open(log, "wb") as f:
                children.append(
                    subprocess.Popen(
                        [*cmd, "--process-id", str(i)],
                        stdout=f,
                        stderr=subprocess.STDOUT,
                        env=env,
                        cwd=tmp_path,
                    )
                )
        codes = [child.wait(timeout=TIMEOUT) for child in children]
    finally:
        for child in children:
            if child.poll() is None:
                child.kill()
    said = [log.read_text() for log in logs]
    assert codes == [0] * processes, "\n".join(said)
    assert "solving in 16 lanes (2 devices in each of 2 processes)" in said[0], said[0]
    assert all("wrote" not in text for text in said[1:])  # the others write nothing
    for name in CASES:
        assert_same_case(reference / name, out / name)
        run, ref = (io.read_json(d / name / "run.json")["summary"] for d in (out, reference))
        machine, ref_machine = run.pop("versions")["machine"], ref.pop("versions")["machine"]
        assert (machine["processes"], len(machine["devices"])) == (processes, 2 * processes)
        assert ref_machine["processes"] == 1
        assert run == ref
