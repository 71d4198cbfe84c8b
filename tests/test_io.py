"""Atomic writes and case folders."""

import json
import os

import numpy as np
import pytest
from matplotlib.figure import Figure

from jaxwalk import io


def names(folder):
    return sorted(p.name for p in folder.iterdir())


def test_write_json_converts_numpy_and_writes_nan_as_null(tmp_path):
    path = io.write_json(
        tmp_path / "run.json",
        {
            "a": np.float32(1.5),
            "b": np.arange(3),
            "c": [np.nan, np.inf, 2.0],
            "d": (np.bool_(True), np.int64(7)),
            "e": tmp_path,
        },
    )
    assert json.loads(path.read_text()) == {
        "a": 1.5,
        "b": [0, 1, 2],
        "c": [None, None, 2.0],
        "d": [True, 7],
        "e": str(tmp_path),
    }
    assert names(tmp_path) == ["run.json"]  # no temporary file left


def test_write_json_rejects_what_json_cannot_hold(tmp_path):
    with pytest.raises(TypeError, match="set"):
        io.write_json(tmp_path / "x.json", {"a": {1, 2}})
    assert names(tmp_path) == []


def test_write_npz_stores_float64_and_strings_without_pickle(tmp_path):
    io.write_npz(
        tmp_path / "s.npz",
        cost=np.array([1.0, np.nan], np.float32),
        converged=np.array([True, False]),
        iterations=np.array([3, 4], np.int32),
        init=np.array(["line", "arc"], dtype=object),
    )
    data = io.read_npz(tmp_path / "s.npz")
    assert data["cost"].dtype == np.float64 and np.isnan(data["cost"][1])
    assert data["converged"].dtype == bool and data["iterations"].dtype == np.int32
    assert data["init"].tolist() == ["line", "arc"]
    assert names(tmp_path) == ["s.npz"]
    with pytest.raises(TypeError, match="'bad'"):
        io.write_npz(tmp_path / "t.npz", bad=np.array([{"a": 1}], dtype=object))


def test_text_bytes_and_figure(tmp_path):
    io.write_text(tmp_path / "a.md", "é\n")
    io.write_bytes(tmp_path / "sub" / "b.bin", b"\x00\x01")  # missing folders are made
    fig = Figure()
    fig.add_subplot().plot([0, 1], [1, 0])
    io.save_figure(fig, tmp_path / "c.png")
    assert (tmp_path / "a.md").read_text(encoding="utf-8") == "é\n"
    assert (tmp_path / "sub" / "b.bin").read_bytes() == b"\x00\x01"
    assert (tmp_path / "c.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert names(tmp_path) == ["a.md", "c.png", "sub"]


def test_new_files_get_the_usual_permissions(tmp_path):
    umask = os.umask(0o022)
    try:
        io.write_text(tmp_path / "a.txt", "x")
    finally:
        os.umask(umask)
    assert (tmp_path / "a.txt").stat().st_mode & 0o777 == 0o644


def test_crash_before_rename_keeps_the_old_file(tmp_path, monkeypatch):
    path = io.write_json(tmp_path / "run.json", {"old": 1})

    def crash(src, dst):
        raise KeyboardInterrupt  # e.g. the job killed between write and rename

    monkeypatch.setattr(os, "replace", crash)
    with pytest.raises(KeyboardInterrupt):
        io.write_json(path, {"new": 2})
    monkeypatch.undo()
    assert json.loads(path.read_text()) == {"old": 1}
    assert names(tmp_path) == ["run.json"]


def test_crash_mid_write_keeps_the_old_file(tmp_path):
    path = io.write_bytes(tmp_path / "best.npz", b"old")
    with pytest.raises(RuntimeError), io.atomic_open(path) as f:
        f.write(b"half a fi")
        raise RuntimeError("killed")
    assert path.read_bytes() == b"old"
    assert names(tmp_path) == ["best.npz"]


def test_fsync_happens_before_the_rename(tmp_path, monkeypatch):
    events = []
    real_fsync, real_replace = os.fsync, os.replace
    monkeypatch.setattr(os, "fsync", lambda fd: (events.append("fsync"), real_fsync(fd))[1])
    monkeypatch.setattr(
        os, "replace", lambda a, b: (events.append("replace"), real_replace(a, b))[1]
    )
    io.write_text(tmp_path / "a.txt", "x")
    assert events[:2] == ["fsync", "replace"]
