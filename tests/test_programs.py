"""The stored traced programs (`jaxwalk.programs`): a program is traced once per key, a later
process loads it instead of tracing, what it computes is what the traced function computes,
and anything the trace depends on makes another key."""

import copy
import dataclasses
import functools
import warnings

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxwalk import programs


@functools.partial(jax.jit, static_argnames=("power",))
def _poly(tree, scale, power):
    return {"y": tree["a"] ** power * scale + jnp.sum(tree["b"]), "n": tree["a"].shape[0]}


@pytest.fixture
def store(tmp_path, monkeypatch):
    """An empty store in tmp_path, and a fresh process's memory of it (`forget`)."""
    monkeypatch.setattr(programs, "folder", lambda: tmp_path)
    monkeypatch.setattr(programs, "_calls", {})
    monkeypatch.setattr(programs, "counts", {"traced": 0, "loaded": 0})

    def forget():
        programs._calls.clear()

    return tmp_path, forget


def _args(n=5):
    a = np.linspace(-1.0, 2.0, n)
    return ({"a": a, "b": np.arange(3.0)}, np.float64(1.5))


def test_a_program_is_traced_once_then_loaded_and_computes_what_its_function_does(store):
    folder, forget = store
    args = _args()
    first = programs.call("poly", _poly, args, (3,))
    assert programs.counts == {"traced": 1, "loaded": 0}
    assert len(list(folder.glob("poly-*.jaxexport"))) == 1
    expected = _poly(*args, 3)
    np.testing.assert_array_equal(np.asarray(first["y"]), np.asarray(expected["y"]))
    assert int(first["n"]) == 5

    programs.call("poly", _poly, args, (3,))  # this process: from memory
    assert programs.counts == {"traced": 1, "loaded": 0}
    forget()  # another process: from the file, not traced again, the same numbers
    again = programs.call("poly", _poly, args, (3,))
    assert programs.counts == {"traced": 1, "loaded": 1}
    np.testing.assert_array_equal(np.asarray(again["y"]), np.asarray(first["y"]))
    assert not list(folder.glob(".*tmp"))  # written by rename: nothing half-written left


def test_shapes_static_arguments_and_structure_make_other_keys_values_do_not(store):
    folder, _ = store
    programs.call("poly", _poly, _args(), (3,))
    tree, scale = _args()
    programs.call("poly", _poly, ({"a": tree["a"] + 7.0, "b": tree["b"]}, scale * 2), (3,))
    assert programs.counts["traced"] == 1  # other numbers, the same program
    programs.call("poly", _poly, _args(6), (3,))
    programs.call("poly", _poly, _args(), (2,))
    programs.call("poly", _poly, ({"a": tree["a"], "b": tree["b"].astype(np.int32)}, scale), (3,))
    assert programs.counts["traced"] == 4
    assert len(list(folder.glob("poly-*.jaxexport"))) == 4


def test_an_unreadable_stored_program_is_traced_again_and_rewritten(store):
    folder, forget = store
    args = _args()
    programs.call("poly", _poly, args, (3,))
    (path,) = folder.glob("poly-*.jaxexport")
    path.write_bytes(b"not a program")
    forget()
    with pytest.warns(UserWarning, match="unreadable stored program"):
        out = programs.call("poly", _poly, args, (3,))
    assert programs.counts == {"traced": 2, "loaded": 0}
    np.testing.assert_array_equal(np.asarray(out["y"]), np.asarray(_poly(*args, 3)["y"]))
    forget()
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        programs.call("poly", _poly, args, (3,))
    assert programs.counts["loaded"] == 1


def test_a_robot_is_keyed_by_its_model_and_spec_numbers_not_its_identity(biped):
    robot = biped
    twin = dataclasses.replace(robot)  # another object, the same robot
    assert twin is not robot
    assert programs.robot_digest(twin) == programs.robot_digest(robot)
    heavier = copy.copy(robot.mj_model)
    heavier.body_mass[1] += 0.5
    assert programs.robot_digest(dataclasses.replace(robot, mj_model=heavier)) != (
        programs.robot_digest(robot)
    )
    limits = robot.torque_limit.copy()
    limits[0, 1] *= 1.0 + 1e-12
    assert programs.robot_digest(dataclasses.replace(robot, torque_limit=limits)) != (
        programs.robot_digest(robot)
    )
