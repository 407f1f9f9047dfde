"""Strict JSON in and out: written atomically and read back; a hostile file (not JSON,
nested past the parser's depth, the wrong kind, too large) is one DataError naming it."""

from __future__ import annotations

import math

import pytest

from pipeline.data.jsonio import read_json, write_json
from pipeline.errors import DataError


def test_written_then_read_back_with_non_finite_as_null(tmp_path):
    path = tmp_path / "r.json"
    write_json(path, {"a": 1.5, "b": [math.nan, math.inf], "c": {"d": 2}})
    assert read_json(path) == {"a": 1.5, "b": [None, None], "c": {"d": 2}}
    assert not list(tmp_path.glob("*.tmp-*"))


@pytest.mark.parametrize(
    "text, kind, words",
    [
        ("[" * 100_000 + "]" * 100_000, list, "nested too deeply"),
        ('{"a":' * 100_000 + "1" + "}" * 100_000, dict, "nested too deeply"),
        ("not json", dict, "not readable JSON"),
        ("[1, 2]", dict, "expected a JSON object, got list"),
        ('{"a": 1}', list, "expected a JSON array, got dict"),
        (b"\xff\xfe\x00garbage", dict, "not readable JSON"),
    ],
)
def test_hostile_files_are_one_data_error(tmp_path, text, kind, words):
    """Probe defect: a deeply nested metrics.json raised RecursionError in `pipeline summary`."""
    path = tmp_path / "h.json"
    path.write_bytes(text if isinstance(text, bytes) else text.encode())
    with pytest.raises(DataError, match=words) as e:
        read_json(path, kind=kind)
    assert str(path) in str(e.value) and "\n" not in str(e.value)


def test_a_file_over_the_limit_is_refused_before_reading(tmp_path):
    path = tmp_path / "big.json"
    path.write_text("[" + "0," * 1000 + "0]")
    with pytest.raises(DataError, match="over the limit 100"):
        read_json(path, kind=list, limit=100)
