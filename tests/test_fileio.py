"""itire.fileio: one atomic write for every file itire produces."""

from __future__ import annotations

import os
import stat

import pytest

from itire.fileio import atomic_path, write_atomic


def test_write_atomic_text_and_bytes(tmp_path):
    p = tmp_path / "a.json"
    write_atomic(p, "µε {}\n")
    assert p.read_bytes() == "µε {}\n".encode()
    write_atomic(p, b"\x00\x01")
    assert p.read_bytes() == b"\x00\x01"
    assert sorted(os.listdir(tmp_path)) == ["a.json"]  # no temporary left behind
    assert stat.S_IMODE(p.stat().st_mode) == 0o644


def test_a_failure_keeps_the_old_file_and_leaves_no_temporary(tmp_path):
    p = tmp_path / "tire.yaml"
    p.write_text("old\n")
    with pytest.raises(RuntimeError), atomic_path(p) as tmp:
        tmp.write_text("half")
        raise RuntimeError("writer failed")
    assert p.read_text() == "old\n"
    assert sorted(os.listdir(tmp_path)) == ["tire.yaml"]


def test_the_temporary_is_hidden_beside_the_target_and_ends_with_its_name(tmp_path):
    p = tmp_path / "run.asc.gz"
    with atomic_path(p) as tmp:
        assert tmp.parent == tmp_path and tmp.name.startswith(".") and tmp.name.endswith("-run.asc.gz")
        assert tmp.exists() and not p.exists()
        tmp.write_bytes(b"x")
    assert p.read_bytes() == b"x" and not tmp.exists()


def test_the_mode_of_a_replaced_file_is_kept(tmp_path):
    p = tmp_path / "status.json"
    p.write_text("{}")
    p.chmod(0o600)
    write_atomic(p, "{}")
    assert stat.S_IMODE(p.stat().st_mode) == 0o600


def test_a_missing_folder_raises_before_anything_is_written(tmp_path):
    with pytest.raises(FileNotFoundError):
        write_atomic(tmp_path / "nope" / "x.csv", "a")
    assert not (tmp_path / "nope").exists()
