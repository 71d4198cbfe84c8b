"""A sweep killed mid-way resumes: finished cases are kept as they are, the rest is completed;
and the same case and seed give bit-identical files in another process, whatever lanes of
whatever pool they are solved in.

Runs the real CLI in a child process on a small 3-case sweep (seeds 3, 1 and 3 again of
`test_search`'s SMALL case), whose cases share one pool of 12 lanes: kill -9 once the first
case's run.json is written, then rerun to completion (the two cases left, in a pool of 8). The
child uses the session's persistent compilation cache (conftest), and its case is SMALL's in
every setting that reaches the compiled programs but the number of lanes. The third case, made
by the rerun in lanes 4-7 of 8, repeats the first, made by the killed process in lanes 0-3 of
12. Slow (two jax start-ups and two small solves).
"""

import dataclasses
import os
import signal
import subprocess
import sys
import time

import jax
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


def test_killed_sweep_resumes(tmp_path):
    toml, out = tmp_path / "tiny.toml", tmp_path / "out"
    toml.write_text(SWEEP)
    for case in load_sweep(toml):  # SMALL's programs: the same case but for name and seed
        assert dataclasses.replace(case, name=SMALL.name, seed=SMALL.seed) == SMALL
    env = {
        **os.environ,
        "XLA_FLAGS": os.environ["XLA_FLAGS"],  # conftest's: jaxwalk's flags and the user's
        "JAXWALK_CACHE": jax.config.jax_compilation_cache_dir,  # the session's (conftest)
        "PYTHONUNBUFFERED": "1",  # the log shows each stage as it happens
    }
    log = tmp_path / "first.log"
    with open(log, "wb") as f:
        child = subprocess.Popen(
            sweep_cmd(toml, out), stdout=f, stderr=subprocess.STDOUT, env=env, cwd=tmp_path
        )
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

    rerun = subprocess.run(
        sweep_cmd(toml, out), capture_output=True, text=True, env=env, cwd=tmp_path,
        timeout=TIMEOUT,
    )  # fmt: skip
    assert rerun.returncode == 0, rerun.stdout + rerun.stderr
    assert all(records.case_complete(out / name) for name in CASES)
    # a case killed between run.json and its report gets its report on the rerun
    assert all((out / name / "summary.md").is_file() for name in CASES)
    assert all(name in (out / "summary.md").read_text() for name in CASES)  # the sweep's table
    for name, mtime in before.items():
        assert (out / name / "run.json").stat().st_mtime_ns == mtime, f"{name} was rewritten"
        said = [line for line in rerun.stdout.splitlines() if line.startswith(f"case {name}:")]
        assert said and said[0].endswith("skipped"), rerun.stdout
    assert "again" not in before  # made by the rerun, from the same case and seed as seed0
    # ... in another process, in lanes 4-7 of a pool of 8 where seed0 had lanes 0-3 of 12
    for name in ("solutions.npz", "best.npz"):
        made, remade = io.read_npz(out / "seed0" / name), io.read_npz(out / "again" / name)
        assert made.keys() == remade.keys()
        for key in made:
            assert made[key].tobytes() == remade[key].tobytes(), f"{name}: {key} differs"
    first, again = (io.read_json(out / n / "run.json")["summary"] for n in ("seed0", "again"))
    assert first.pop("versions")["machine"] == again.pop("versions")["machine"]
    assert first == again
