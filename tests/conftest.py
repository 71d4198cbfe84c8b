"""Strict numerics for every test: float64 available, rank promotion an error."""

from jaxwalk.runtime import set_xla_flags  # imports no jax

set_xla_flags()  # jaxwalk's XLA flags, kept beside any the user set (--xla_cpu_max_isa=AVX2)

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
