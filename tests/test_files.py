"""Atomic writes keep the old file when the writer fails, and leave nothing behind."""

from __future__ import annotations

import json

import pytest

from gearshift_env.files import atomic, write_json


def test_a_failed_write_keeps_the_old_file_and_no_temporary(tmp_path):
    path = tmp_path / "sub" / "summary.json"
    write_json(path, {"J": 1.0})
    with pytest.raises(RuntimeError), atomic(path) as tmp:
        assert tmp.suffix == ".json" and tmp.parent == path.parent
        tmp.write_text("{half")
        raise RuntimeError("interrupted")
    assert json.loads(path.read_text()) == {"J": 1.0}
    assert sorted(p.name for p in path.parent.iterdir()) == ["summary.json"]
    write_json(path, {"J": 2.0})
    assert json.loads(path.read_text()) == {"J": 2.0}
