"""The outside solvers' interface (`jaxwalk bench peers`): the derivatives and sparsity IPOPT is
given. The second-order and whole-Jacobian checks compile for minutes: `pytest -m slow`."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxwalk import certify
from jaxwalk import problem as P
from jaxwalk.config import CaseConfig


def _points(problem, n, seed=0):
    from jaxwalk.search import initial_guesses  # jitted: traced once, not op by op

    ctrl, _ = initial_guesses(problem, jax.random.PRNGKey(seed), n, "arc", "float64")
    rng = np.random.default_rng(seed)
    return np.asarray(problem.x_of(ctrl)) + 0.05 * rng.standard_normal((n, problem.n_free))


def test_casadi_nonzeros_follow_the_pattern():
    """_nonzeros puts every entry where the pattern says (casadi stores column-major)."""
    ca = pytest.importorskip("casadi")
    from jaxwalk import peers

    rng = np.random.default_rng(0)
    nz = rng.uniform(size=(7, 5)) > 0.5
    a = rng.standard_normal((7, 5))
    dm = peers._nonzeros(peers._sparsity(nz), a)
    np.testing.assert_array_equal(np.asarray(ca.densify(dm)), np.where(nz, a, 0.0))
    sym = a[:5] + a[:5].T
    up = peers._nonzeros(peers._sparsity(np.ones((5, 5), bool), upper=True), sym)
    np.testing.assert_array_equal(np.asarray(ca.densify(up)), np.triu(sym))


@pytest.mark.slow
def test_sparsity_covers_the_jacobian_and_hessian(paper):
    """No nonzero of the exact Jacobian falls outside `structure`'s pattern at other points, and
    the pattern is not dense."""
    from jaxwalk import peers

    x = _points(paper, 3, seed=4)
    j_nz, h_nz = peers.structure(paper, x[0])
    jac = certify.jacobian(paper)
    for xi in x[1:]:
        _, _, _, _, je, ji = jac(jnp.asarray(xi))
        j = np.abs(np.concatenate([np.asarray(je), np.asarray(ji)]))
        assert not j[~j_nz].any()
    assert j_nz.mean() < 0.5
    assert np.array_equal(h_nz, h_nz.T)


@pytest.mark.slow
def test_nlp_hessian_matches_finite_differences(biped):
    """The exact Lagrangian Hessian against central differences of the exact gradient, float64
    (a small case: the forward-over-reverse program compiles for minutes)."""
    prob = P.make_problem(biped, CaseConfig(name="t", n_ctrl=8, n_via=12))
    x = _points(prob, 1, seed=5)[0]
    jac = jax.jit(P.nlp_jacobian(prob))
    _, c_eq, c_in, *_ = jac(jnp.asarray(x))
    rng = np.random.default_rng(1)
    lam_eq = rng.standard_normal(c_eq.shape)
    lam_in = rng.uniform(0, 1, c_in.shape) * (rng.uniform(size=c_in.shape) > 0.8)
    sigma = 0.7
    h = np.asarray(jax.jit(P.nlp_hessian(prob))(jnp.asarray(x), sigma, lam_eq, lam_in))

    def grad_l(x):
        _, _, _, g, je, ji = jac(jnp.asarray(x))
        return np.asarray(sigma * g + lam_eq @ je + lam_in @ ji)

    eps = 1e-5
    fd = np.stack(
        [(grad_l(x + eps * e) - grad_l(x - eps * e)) / (2 * eps) for e in np.eye(len(x))], 1
    )
    scale = np.abs(fd).max()
    np.testing.assert_allclose(h, h.T, atol=1e-9 * scale)
    np.testing.assert_allclose(h, fd, atol=1e-4 * scale)


def test_peers_table_says_how_each_peer_ran_and_where_it_was_capped():
    """The markdown of `bench peers`: a capped start is marked, the IPOPT options given with
    --ipopt-option are named, and the time per certified start counts certified starts only."""
    from jaxwalk.bench import _peers_markdown

    def start(i, cert, cpu, cap, **extra):
        return {"start": i, "cost_J": 6.45 + i, "certified": cert, "stationarity": 0.3,
                "iterations": 10 + i, "cpu_s": cpu, "capped_at_s": cap, **extra}  # fmt: skip

    opts = {"hessian": "limited-memory", "ipopt_options": {"limited_memory_max_history": 100}}
    res = {
        "starts": 2,
        "config": {"name": "peers"},
        "machine": {"cpu": "some CPU"},
        "solvers": {
            "jaxwalk": {"starts": [start(0, True, 20.0, None), start(1, True, 20.0, None)],
                        "n_certified": 2, "cpu_s_per_certified_start": 20.0},
            "ipopt": {"starts": [start(0, False, 600.5, 600.0, **opts),
                                 start(1, True, 100.0, 600.0, **opts)],
                      "n_certified": 1, "cpu_s_per_certified_start": 700.5},
        },
    }  # fmt: skip
    md = _peers_markdown(res)
    assert "options limited_memory_max_history = 100" in md
    assert "stopped on its own test on 1 of 2" in md
    capped = "6.45 J, stat 3.0e-01, 10 it, 600 s (capped)"
    assert f"| 0 | 6.45 J, certified, 10 it, 20 s | {capped} |" in md
    assert "| 1 | 7.45 J, certified, 11 it, 20 s | 7.45 J, certified, 11 it, 100 s |" in md
    assert "ipopt: 1 certified, 700 CPU s per certified start" in md
    # starts given by index: the title names them and the rows follow them
    res["starts"], res["start_indices"] = 2, [3, 126]
    for r in res["solvers"].values():
        r["starts"] = [dict(p, start=i) for p, i in zip(r["starts"], (3, 126))]
    md = _peers_markdown(res)
    assert "same 2 starts (3, 126) of `peers`" in md
    assert "| 126 | 7.45 J, certified" in md and "| 0 |" not in md


def test_peer_starts_by_index_are_the_first_starts_rows():
    """`bench peers --start-index`: start i's guess is the one the first-K run (and the search)
    gives start i, whichever other starts are listed with it."""
    from jaxwalk.bench import peer_starts

    _, first = peer_starts("sweeps/paper.toml", 3)
    _, listed = peer_starts("sweeps/paper.toml", [2, 0])
    np.testing.assert_array_equal(listed, first[[0, 2]])
