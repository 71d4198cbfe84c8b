"""Strict numerics for every test: float64 available, rank promotion an error; the command
line's persistent compilation cache ($JAXWALK_CACHE, default ~/.cache/jaxwalk/xla) from the
first test on, so that a program compiles once per machine, and once per session on a cold one
(the sweep that `test_sweep_resume` runs in a child process reuses `test_search`'s programs)."""

import os

from jaxwalk.runtime import DEVICES_ENV, setup_jax

# One CPU device, in this process and in the sweeps its tests run in child processes (which
# inherit the environment), whatever the machine's cores: the tests that need two devices ask for
# them in $XLA_FLAGS, and every other program compiles for one device once.
os.environ[DEVICES_ENV] = "1"
# jaxwalk's XLA flags, kept beside any the user set (--xla_cpu_max_isa=AVX2), before jax starts
setup_jax(x64=True)

import jax  # noqa: E402
import pytest  # noqa: E402

jax.config.update("jax_numpy_rank_promotion", "raise")


def model_bytes(m):
    import mujoco
    import numpy as np

    buf = np.zeros(mujoco.mj_sizeModel(m), np.uint8)
    mujoco.mj_saveModel(m, None, buf)
    return buf.tobytes()


@pytest.fixture(scope="session")
def biped():
    """biped12, shared by every test: none may change it (a test that did would change the
    physics of the tests after it and the key of every program traced for it)."""
    from jaxwalk.robot import load_robot

    robot = load_robot("biped12")
    before = model_bytes(robot.mj_model)
    yield robot
    assert model_bytes(robot.mj_model) == before, "a test changed the shared biped12 model"


@pytest.fixture(scope="session")
def paper(biped):
    """The paper's case (defaults: Np 12, 48 via points), shared so that its compiled functions
    (`certify.jacobian` is cached per problem) compile once per test session."""
    from jaxwalk.config import CaseConfig
    from jaxwalk.problem import make_problem

    return make_problem(biped, CaseConfig(name="paper"))


# Under pytest-xdist (`-n 2 --dist loadgroup`, pyproject.toml's default) each group of modules
# runs in one worker: the modules that share a layout's compiled programs (SMALL's search and the
# sweep that resumes on its stored programs; the paper layout's certificate) compile them once,
# and a module's fixtures are built once. Every other module is a group of its own.
SHARED = {
    "test_search.py": "small_layout",
    "test_sweep_resume.py": "small_layout",
    "test_problem.py": "paper_layout",
    "test_certify.py": "paper_layout",
    "test_peers.py": "paper_layout",
    "test_sole_polygon.py": "paper_layout",
}


@pytest.fixture(scope="module", autouse=True)
def _memory_back_after_each_module():
    """The two workers share the machine's memory: a module's compiled programs are let go when
    it ends (the next module that needs one loads it from the persistent cache), so that one
    worker's executables and the other's compile (and a sweep test's child) fit together."""
    yield
    from jaxwalk import search

    search.release_programs()  # forget the programs, collect, hand the heap back (glibc)


def pytest_collection_modifyitems(config, items):
    for item in items:
        item.add_marker(pytest.mark.xdist_group(SHARED.get(item.path.name, item.path.name)))
