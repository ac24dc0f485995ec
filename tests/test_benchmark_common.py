"""What the benchmark commands share (hexapole_bringup.benchmark_common): the Markdown table and the working directory."""

from __future__ import annotations

import tempfile

import pytest

from hexapole_bringup.benchmark_common import table, work_directory


def test_table_is_markdown_with_one_line_per_row():
    lines = table(["a", "b"], [[1, 2.5], ["x", None]]).splitlines()
    assert lines == ["| a | b |", "| --- | --- |", "| 1 | 2.5 |", "| x | None |"]


def test_a_temporary_work_directory_is_removed_after_success(tmp_path, monkeypatch):
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))
    with work_directory(None, "bench-", "benchmark-x", "logs") as work:
        assert work.is_dir() and work.parent == tmp_path
        (work / "log").write_text("kept while running")
    assert not work.exists()


def test_a_failed_benchmark_keeps_its_work_directory_and_names_it(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))
    with pytest.raises(RuntimeError, match="boom"), work_directory(None, "bench-", "benchmark-x", "node logs") as work:
        raise RuntimeError("boom")
    assert work.is_dir()
    assert capsys.readouterr().err.strip() == f"benchmark-x: failed; node logs kept in {work}"


def test_a_given_work_directory_is_made_and_left_in_place(tmp_path):
    kept = tmp_path / "a" / "b"
    with work_directory(kept, "bench-", "benchmark-x", "logs") as work:
        assert work == kept and work.is_dir()
    assert kept.is_dir()
