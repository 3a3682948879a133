"""Atomic writes, the config loader and the CLI's one-line errors."""

from __future__ import annotations

import dataclasses
import json
import subprocess
import sys

import pytest

from testbed.errors import ConfigError
from testbed.io import atomic
from testbed.io.config import from_mapping, load_toml


def test_atomic_write_replaces_and_leaves_no_temp(tmp_path):
    target = tmp_path / "out" / "a.json"
    atomic.write_json(target, {"x": 1})
    atomic.write_json(target, {"x": 2})
    assert json.loads(target.read_text()) == {"x": 2}
    assert [p.name for p in target.parent.iterdir()] == ["a.json"]


def test_atomic_write_failure_keeps_old_file(tmp_path):
    target = tmp_path / "a.txt"
    atomic.write_text(target, "old")
    with pytest.raises(RuntimeError), atomic.atomic_path(target) as tmp:
        tmp.write_text("half")
        raise RuntimeError("interrupted")
    assert target.read_text() == "old"
    assert [p.name for p in tmp_path.iterdir()] == ["a.txt"]


@dataclasses.dataclass(frozen=True)
class _Inner:
    k: float = 1.0


@dataclasses.dataclass(frozen=True)
class _Cfg:
    name: str
    rate: float = 2.0
    n: int = 3
    pos: tuple[float, float, float] = (0.0, 0.0, 0.0)
    inner: _Inner = dataclasses.field(default_factory=_Inner)


def test_from_mapping_fills_defaults_and_coerces():
    cfg = from_mapping(_Cfg, {"name": "a", "rate": 5, "pos": [1, 2, 3], "inner": {"k": 4}})
    assert cfg == _Cfg(name="a", rate=5.0, pos=(1.0, 2.0, 3.0), inner=_Inner(4.0))


@pytest.mark.parametrize(
    ("data", "fragment"),
    [
        ({}, "missing required key 'name'"),
        ({"name": "a", "bogus": 1}, "unknown key(s) bogus"),
        ({"name": "a", "rate": "fast"}, "cfg.rate: expected a number"),
        ({"name": "a", "n": 1.5}, "cfg.n: expected an integer"),
        ({"name": "a", "pos": [1, 2]}, "cfg.pos: expected 3 values"),
        ({"name": "a", "inner": {"k": "x"}}, "cfg.inner.k"),
    ],
)
def test_from_mapping_errors_name_the_key(data, fragment):
    with pytest.raises(ConfigError, match=fragment.replace("(", r"\(").replace(")", r"\)")):
        from_mapping(_Cfg, data, "cfg")


def test_load_toml_errors(tmp_path):
    with pytest.raises(ConfigError, match="not found"):
        load_toml(tmp_path / "missing.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("x = = 1")
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_toml(bad)


def test_cli_error_is_one_line():
    proc = subprocess.run(
        [sys.executable, "-m", "testbed", "bench", "--only", "no-such-group"],
        capture_output=True, text=True, check=False,
    )
    assert proc.returncode == 2
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and "no-such-group" in lines[0]
    assert "Traceback" not in proc.stderr


def test_atomic_outputs_get_the_umask_mode(tmp_path):
    import os
    import stat

    target = atomic.write_text(tmp_path / "a.txt", "x")
    mask = os.umask(0)
    os.umask(mask)
    assert stat.S_IMODE(target.stat().st_mode) == 0o666 & ~mask


def test_remove_temporaries_deletes_only_atomic_leftovers(tmp_path):
    import os
    import tempfile

    keep = atomic.write_text(tmp_path / "run.json", "{}")
    fd, leftover = tempfile.mkstemp(prefix=".run.json.", suffix=".json", dir=tmp_path)
    os.close(fd)
    (tmp_path / ".hidden_config").write_text("x")
    removed = atomic.remove_temporaries(tmp_path)
    assert [p.name for p in removed] == [os.path.basename(leftover)]
    assert keep.exists() and (tmp_path / ".hidden_config").exists()
