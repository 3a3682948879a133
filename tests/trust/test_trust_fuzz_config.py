"""Fuzzing the TOML loaders: random documents and mutated copies of the real files make
``load_sensors_config`` raise only ``ConfigError``, ``load_airframe`` only ``AssetError`` /
``ConfigError``, and ``load_keyring`` only ``KeyringError`` / ``ConfigError``.

``DPI_FUZZ=long`` runs 10 000 examples per test (profiles in ``tests/conftest.py``).
"""

from __future__ import annotations

import dataclasses
import datetime
import json
import math
import os
import shutil
import tomllib
import typing
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from fuzz.mutations import mutate, operations
from hypothesis import event, example, given, settings
from hypothesis import strategies as st

from testbed.errors import AssetError, ConfigError
from testbed.io.paths import AIRFRAMES_DIR
from testbed.sensing.suite import DEFAULT_SENSORS_TOML, SensorsConfig, load_sensors_config
from testbed.sim.airframe import load_airframe
from testbed.trust.auth import generate_keyring, load_keyring

FUZZ = settings.get_profile("dpi-fuzz-" + os.environ.get("DPI_FUZZ", "short"))
M300_TOML = AIRFRAMES_DIR / "m300.toml"


# ----------------------------------------------------------------------------- TOML writer


def _key(k: str) -> str:
    return json.dumps(k)  # a TOML basic string is a valid quoted key


def _value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        return "nan" if math.isnan(v) else repr(v)  # 'inf', '-inf', '1e+300' are TOML
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, datetime.date):
        return v.isoformat()
    if isinstance(v, list):
        return "[" + ", ".join(_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{_key(k)} = {_value(x)}" for k, x in v.items()) + "}"
    raise TypeError(type(v))


def dump_toml(doc: dict[str, Any]) -> str:
    """A document to TOML: top-level tables as [sections], deeper ones inline."""
    lines = [f"{_key(k)} = {_value(v)}" for k, v in doc.items() if not isinstance(v, dict)]
    for k, v in doc.items():
        if isinstance(v, dict):
            lines.append(f"[{_key(k)}]")
            lines += [f"{_key(kk)} = {_value(vv)}" for kk, vv in v.items()]
    return "\n".join(lines) + "\n"


def test_toml_writer_round_trips_the_real_files():  # the fuzz below relies on the writer
    for path in (DEFAULT_SENSORS_TOML, M300_TOML):
        doc = tomllib.loads(path.read_text())
        assert tomllib.loads(dump_toml(doc)) == doc


# ----------------------------------------------------------------------------- strategies

text = st.text(st.characters(blacklist_categories=("Cs",)), max_size=8)
scalar = st.one_of(
    st.booleans(), st.integers(-(2**63), 2**63 - 1), st.floats(allow_nan=True),
    st.sampled_from([0, -1, 1e-320, 1e308, -1e308, 0.0, -0.0, 1e6, 2**53]), text,
    st.dates(), st.datetimes().map(lambda d: d.replace(microsecond=0)),
)
value = st.recursive(scalar, lambda inner: st.one_of(
    st.lists(inner, max_size=5), st.dictionaries(text, inner, max_size=3)), max_leaves=12)


def _schema_keys(cls: type) -> dict[str, list[str]]:
    hints = typing.get_type_hints(cls)
    out = {}
    for f in dataclasses.fields(cls):
        sub = hints[f.name]
        out[f.name] = [g.name for g in dataclasses.fields(sub)] if dataclasses.is_dataclass(
            sub) else []
    return out


SENSOR_KEYS = _schema_keys(SensorsConfig)
DEFAULTS = tomllib.loads(DEFAULT_SENSORS_TOML.read_text())


@st.composite
def sensors_documents(draw) -> dict[str, Any]:
    """Documents close to the schema: real table and key names (so validation runs deep), the
    documented defaults as the starting point, random values and unknown keys mixed in."""
    doc: dict[str, Any] = {}
    for table in draw(st.lists(st.sampled_from([*SENSOR_KEYS, "bogus"]), unique=True,
                               max_size=len(SENSOR_KEYS) + 1)):
        keys = SENSOR_KEYS.get(table, [])
        base = dict(DEFAULTS.get(table, {})) if draw(st.booleans()) else {}
        for k in draw(st.lists(st.sampled_from([*keys, "bogus"]), max_size=4)):
            base[k] = draw(value)
        doc[table] = base if draw(st.integers(0, 20)) else draw(value)
    return doc


@pytest.fixture(scope="module")
def scratch(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("fuzz_toml")
    shutil.copy(AIRFRAMES_DIR / "m300.urdf", d / "m300.urdf")
    return d


text_ops = operations(("delete", "insert", "replace"), 5, 4)


# ----------------------------------------------------------------------------- sensors


def _load_sensors(path: Path) -> None:
    try:
        cfg = load_sensors_config(path)
    except ConfigError:
        event("refused")  # --hypothesis-show-statistics shows how often each outcome came up
        return
    event("loaded")
    # the loader refuses non-finite numbers, so every float it lets through is finite
    assert all(math.isfinite(v) for v in _floats(cfg))


def _floats(node: Any):
    """Every float in a (nested) dataclass of settings."""
    if dataclasses.is_dataclass(node):
        for f in dataclasses.fields(node):
            yield from _floats(getattr(node, f.name))
    elif isinstance(node, tuple | list):
        for v in node:
            yield from _floats(v)
    elif isinstance(node, float):
        yield node


@pytest.mark.slow
@FUZZ
@given(doc=sensors_documents())
def test_sensors_config_documents_only_raise_config_error(scratch, doc):
    path = scratch / "sensors.toml"
    path.write_text(dump_toml(doc))
    _load_sensors(path)


@FUZZ
@given(ops=text_ops)
@example(ops=[("insert", 0, b"\x80")])  # not UTF-8: was UnicodeDecodeError
def test_mutated_sensors_file_only_raises_config_error(scratch, ops):
    path = scratch / "sensors_text.toml"
    path.write_bytes(mutate(DEFAULT_SENSORS_TOML.read_bytes(), ops))
    _load_sensors(path)


# ----------------------------------------------------------------------------- airframe

M300_DOC = tomllib.loads(M300_TOML.read_text())


def _paths(node: Any, prefix: tuple = ()) -> list[tuple]:
    out = [prefix] if prefix else []
    if isinstance(node, dict):
        for k, v in node.items():
            out += _paths(v, (*prefix, k))
    elif isinstance(node, list):
        for i, v in enumerate(node):
            out += _paths(v, (*prefix, i))
    return out


M300_PATHS = _paths(M300_DOC)


def _mutate_doc(doc: Any, path: tuple, op: str, new: Any) -> Any:
    doc = json.loads(json.dumps(doc))  # deep copy (the airframe file has only JSON types)
    parent = doc
    for k in path[:-1]:
        parent = parent[k]
    last = path[-1]
    if op == "delete":
        del parent[last]
    elif op == "set":
        parent[last] = new
    elif op == "scale" and isinstance(parent[last], int | float) and not isinstance(
            parent[last], bool):
        parent[last] = parent[last] * new if isinstance(new, float) else -parent[last]
    elif op == "extra" and isinstance(parent, dict):
        parent["unknown_key"] = new
    elif op == "grow" and isinstance(parent, list):
        parent.append(parent[-1])
    return doc


airframe_op = st.tuples(st.sampled_from(M300_PATHS),
                        st.sampled_from(["delete", "set", "scale", "extra", "grow"]),
                        st.one_of(value, st.floats(-1e3, 1e3)))


def _load_airframe(path: Path, check_urdf: bool) -> None:
    try:
        a = load_airframe(path, check_urdf=check_urdf)
    except (AssetError, ConfigError):
        event("refused")
        return
    event("loaded")
    assert a.mass > 0 and np.all(np.isfinite(a.rotor_positions))


@pytest.mark.slow
@FUZZ
@given(ops=st.lists(airframe_op, min_size=1, max_size=3), check_urdf=st.booleans())
def test_mutated_airframe_documents_only_raise_asset_error(scratch, ops, check_urdf):
    doc: Any = M300_DOC
    for path, op, new in ops:
        try:
            doc = _mutate_doc(doc, path, op, new)
        except (KeyError, IndexError, TypeError):  # path gone after an earlier mutation
            continue
    target = scratch / "m300.toml"
    target.write_text(dump_toml(doc))
    _load_airframe(target, check_urdf)


@pytest.mark.slow
@FUZZ
@given(ops=text_ops, check_urdf=st.booleans())
@example(ops=[("insert", 0, b"\x80")], check_urdf=True)  # not UTF-8: was UnicodeDecodeError
def test_mutated_airframe_file_only_raises_asset_error(scratch, ops, check_urdf):
    target = scratch / "m300_text.toml"
    target.write_bytes(mutate(M300_TOML.read_bytes(), ops))
    _load_airframe(target, check_urdf)


# ----------------------------------------------------------------------------- keyring

KEYRING_TEXT = {s: generate_keyring(["10.0.0.1", "10.0.0.2"], s, seed=6).to_toml().encode()
                for s in ("ed25519", "hmac-sha256-128")}


@pytest.mark.slow
@FUZZ
@given(scheme=st.sampled_from(sorted(KEYRING_TEXT)), ops=text_ops)
def test_mutated_keyrings_only_raise_config_error(scratch, scheme, ops):
    # KeyringError is a ConfigError; a keyring that still loads has valid 32-byte keys
    path = scratch / "keyring.toml"
    path.write_bytes(mutate(KEYRING_TEXT[scheme], ops))
    try:
        ring = load_keyring(path)
    except ConfigError:
        event("refused")
        return
    event("loaded")
    assert all(v.public_key is None or len(v.public_key) == 32 for v in ring.vehicles.values())
