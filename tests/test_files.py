"""Result files: unique temporary names, whole-folder swaps, nothing left half written."""

import json
import os

import pytest

from clutch_gym import files


def test_atomic_write_leaves_only_the_result(tmp_path):
    target = tmp_path / "result.json"
    files.atomic_write_json(target, {"a": 1})
    files.atomic_write_json(target, {"a": 2})
    assert json.loads(target.read_text()) == {"a": 2}
    assert os.listdir(tmp_path) == ["result.json"]


def test_a_failed_write_keeps_the_previous_file_and_no_temporary(tmp_path):
    target = tmp_path / "result.json"
    files.atomic_write_json(target, {"a": 1})
    with pytest.raises(TypeError):
        files.atomic_write_json(target, {"a": object()})     # not JSON-able: fails mid-way
    assert json.loads(target.read_text()) == {"a": 1}
    assert os.listdir(tmp_path) == ["result.json"]


def test_temporary_names_are_unique_per_writer(tmp_path):
    names = {files.temporary_dir(tmp_path / "out").name for _ in range(20)}
    assert len(names) == 20 and all(n.startswith(".out.") for n in names)


def test_replace_dir_swaps_the_whole_set(tmp_path):
    final = tmp_path / "out"
    first = files.temporary_dir(final)
    (first / "a.txt").write_text("old")
    (first / "only_old.txt").write_text("old")
    files.replace_dir(first, final)
    second = files.temporary_dir(final)
    (second / "a.txt").write_text("new")
    files.replace_dir(second, final)
    assert sorted(os.listdir(final)) == ["a.txt"] and (final / "a.txt").read_text() == "new"
    assert os.listdir(tmp_path) == ["out"]                   # no temporary, no old set left


def test_replace_dir_refuses_a_file_or_a_symlink(tmp_path):
    (tmp_path / "file").write_text("x")
    (tmp_path / "elsewhere").mkdir()
    (tmp_path / "link").symlink_to(tmp_path / "elsewhere")
    for name in ("file", "link"):
        tmp = files.temporary_dir(tmp_path / name)
        with pytest.raises(FileExistsError, match=name):
            files.replace_dir(tmp, tmp_path / name)
    assert (tmp_path / "file").read_text() == "x" and (tmp_path / "link").is_symlink()
