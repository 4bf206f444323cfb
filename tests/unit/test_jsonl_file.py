"""The JSON-lines reader (``floorhop/jsonl_file.py``): whole files and followed files, with the torn
last line a killed writer leaves, complete lines that are not JSON objects, and blank lines."""

from __future__ import annotations

import pytest

from floorhop.jsonl_file import JsonlTail, read_jsonl


def test_a_torn_last_line_is_skipped_and_counted(tmp_path):
    p = tmp_path / "events.jsonl"
    p.write_bytes(b'{"t_s": 1.0, "event": "a"}\n{"t_s": 2.0, "event": "b"}\n{"t_s": 3.0, "ev')
    r = read_jsonl(p)
    assert r.records == [{"t_s": 1.0, "event": "a"}, {"t_s": 2.0, "event": "b"}]
    assert r.torn == 1 and r.malformed == 0


def test_a_whole_last_object_without_its_newline_is_kept(tmp_path):
    p = tmp_path / "status.jsonl"
    p.write_bytes(b'{"a": 1}\n{"b": {"c": [1, 2]}}')
    r = read_jsonl(p)
    assert r.records == [{"a": 1}, {"b": {"c": [1, 2]}}] and r.torn == 0


def test_complete_lines_that_are_not_objects_are_counted_blank_lines_ignored(tmp_path):
    p = tmp_path / "x.jsonl"
    p.write_bytes(b'{"a": 1}\n\nnot json\n[1, 2]\n  \n{"b": 2}\n\xff\xfe\n')
    r = read_jsonl(p)
    assert r.records == [{"a": 1}, {"b": 2}]
    assert r.malformed == 3 and r.torn == 0


def test_a_missing_file_raises_unless_missing_ok(tmp_path):
    with pytest.raises(FileNotFoundError):
        read_jsonl(tmp_path / "none.jsonl")
    r = read_jsonl(tmp_path / "none.jsonl", missing_ok=True)
    assert r.records == [] and r.torn == 0 and r.malformed == 0


def test_the_tail_returns_each_line_once_when_it_is_complete(tmp_path):
    p = tmp_path / "events.jsonl"
    tail = JsonlTail(p)
    assert tail.read_new() == [] and tail.torn == 0  # nothing written yet
    p.write_bytes(b'{"n": 1}\n{"n": 2, "s": "h')
    assert tail.read_new() == [{"n": 1}] and tail.torn == 1
    with open(p, "ab") as f:
        f.write('\u00e9"}\nnot json\n{"n": 3}\n'.encode())  # the rest of line 2, a multi-byte character
    assert tail.read_new() == [{"n": 2, "s": "h\u00e9"}, {"n": 3}]
    assert tail.torn == 0 and tail.malformed == 1
    assert tail.read_new() == []
