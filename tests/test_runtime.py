"""Process settings: how many CPU devices jaxwalk asks XLA for."""

import os

import pytest

from jaxwalk import runtime
from jaxwalk.cli import main
from jaxwalk.io import InputError


def test_the_cpu_is_split_into_a_device_per_core_unless_told_otherwise(monkeypatch):
    count = runtime._COUNT_FLAG
    monkeypatch.setattr(runtime, "available_memory", lambda: 64 * 2**30)
    monkeypatch.setattr(runtime, "usable_cores", lambda: 6)
    assert runtime.host_device_count({}) == 6
    monkeypatch.setattr(runtime, "usable_cores", lambda: 96)
    assert runtime.host_device_count({}) == runtime.MAX_HOST_DEVICES
    # as many as the memory holds: 6 GB, then 2.5 GB a device
    for gb, devices in ((23.0, 7), (16.0, 5), (8.0, 1), (2.0, 1)):
        monkeypatch.setattr(runtime, "available_memory", lambda gb=gb: int(gb * 2**30))
        assert runtime.host_device_count({}) == devices
    monkeypatch.setattr(runtime, "available_memory", lambda: None)  # unknown: the cores decide
    assert runtime.host_device_count({}) == runtime.MAX_HOST_DEVICES
    # chosen: the memory is the user's business
    monkeypatch.setattr(runtime, "available_memory", lambda: 2 * 2**30)
    assert runtime.host_device_count({runtime.DEVICES_ENV: "3"}) == 3
    assert runtime.host_device_count({runtime.DEVICES_ENV: " 1 "}) == 1
    # the user's own count in $XLA_FLAGS wins over both
    flags = f"--xla_cpu_max_isa=AVX2 --{count}=4"
    assert runtime.host_device_count({"XLA_FLAGS": flags, runtime.DEVICES_ENV: "2"}) is None
    for bad in ("0", "-2", "two", "1.5"):
        with pytest.raises(InputError, match=rf"\${runtime.DEVICES_ENV}: .*{bad!r}"):
            runtime.host_device_count({runtime.DEVICES_ENV: bad})

    monkeypatch.setenv("XLA_FLAGS", "--xla_cpu_max_isa=AVX2")
    monkeypatch.setenv(runtime.DEVICES_ENV, "3")
    runtime.set_host_devices()
    assert os.environ["XLA_FLAGS"] == f"--xla_cpu_max_isa=AVX2 --{count}=3"
    runtime.set_host_devices()  # set once: the count is in the flags now
    assert os.environ["XLA_FLAGS"].count(count) == 1
    monkeypatch.setenv("XLA_FLAGS", "")
    monkeypatch.setenv(runtime.DEVICES_ENV, "1")  # one device: jax's default, no flag
    runtime.set_host_devices()
    assert os.environ["XLA_FLAGS"] == ""


def test_a_bad_device_count_is_one_line_naming_the_variable(monkeypatch, capsys, tmp_path):
    monkeypatch.setenv(runtime.DEVICES_ENV, "many")
    assert main(["verify", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and runtime.DEVICES_ENV in err and "'many'" in err


def test_the_device_bench_strips_the_parents_count_and_says_whether_starts_agree():
    from jaxwalk.bench import _devices_markdown, _without_device_count

    flags = "--a=1 --xla_force_host_platform_device_count=2 --b"
    assert _without_device_count(flags) == "--a=1 --b"
    assert _without_device_count("--xla_force_host_platform_device_count=16") == ""
    med = {"wall_s": 100.0, "solve_s": 80.0, "compile_s": 9.5, "cpu_percent_of_wall": 130.0}
    res = {"starts": 4, "config": "sweeps/paper.toml", "pool": 4, "cores": 2, "repeats": 1,
           "every_start_the_same": False,
           "medians": {"1": {**med, "solve_speedup": 1.0}, "2": {**med, "solve_speedup": 1.6}},
           "runs": [{"devices": 1, "repeat": 1, "wall_s": 100.0, "solve_s": 80.0,
                     "compile_s": 9.5, "n_converged": 4}]}  # fmt: skip
    md = _devices_markdown(res)
    assert "**not** the same" in md and "| 2 | 100 | 80 | 9.5 | 130 | 1.60x |" in md
