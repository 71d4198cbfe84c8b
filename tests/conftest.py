"""Strict numerics for every test: float64 available, rank promotion an error."""

import os

# XLA's new CPU fusion emitters blow up on the reverse pass of the unrolled Newton-Euler tree
# (minutes to compile, 50x slower to run); the CLI sets the same flag (jaxwalk/cli.py).
os.environ.setdefault("XLA_FLAGS", "--xla_cpu_use_fusion_emitters=false")

import jax  # noqa: E402
import pytest  # noqa: E402

jax.config.update("jax_enable_x64", True)
jax.config.update("jax_numpy_rank_promotion", "raise")


@pytest.fixture(scope="session")
def biped():
    from jaxwalk.robot import load_robot

    return load_robot("biped12")


@pytest.fixture(scope="session")
def paper(biped):
    """The paper's case (defaults: Np 12, 48 via points), shared so that its compiled functions
    (`certify.jacobian` is cached per problem) compile once per test session."""
    from jaxwalk.config import CaseConfig
    from jaxwalk.problem import make_problem

    return make_problem(biped, CaseConfig(name="paper"))
