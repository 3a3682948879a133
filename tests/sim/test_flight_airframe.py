"""Airframe asset files: loading, errors that name file and key, URDF ⇄ TOML agreement."""

from __future__ import annotations

import math
import shutil

import numpy as np
import pybullet as pb
import pytest

from testbed.errors import AssetError
from testbed.io.paths import AIRFRAMES_DIR
from testbed.sim.airframe import available_airframes, load_airframe
from testbed.sim.vehicle import Vehicle
from testbed.sim.world import World, WorldConfig

SHIPPED = ("m300", "zf_f1200", "octo_test", "mini_quad")


def test_shipped_airframes_load_with_their_documented_facts():
    assert set(SHIPPED) <= set(available_airframes())
    m300, zf, octo, mini = (load_airframe(n) for n in SHIPPED)
    assert (m300.kind, m300.n_rotors, zf.kind, zf.n_rotors, octo.n_rotors, mini.n_rotors) == (
        "quadrotor", 4, "hexacopter", 6, 8, 4)
    # the airframes' published geometry: M300 diagonal wheelbase 0.895 m (arm 0.4475 m);
    # ZF-F1200 arm 0.6 m, arms 60° apart
    assert np.allclose(np.hypot(*m300.rotor_positions[:, :2].T), 0.4475, atol=1e-4)
    assert np.allclose(np.hypot(*zf.rotor_positions[:, :2].T), 0.6, atol=1e-5)
    ang = np.sort(np.degrees(np.arctan2(zf.rotor_positions[:, 1], zf.rotor_positions[:, 0])) % 360)
    assert np.allclose(np.diff(ang), 60.0, atol=1e-3)
    # span = wheelbase + one propeller diameter (21 in, 22 in)
    assert math.isclose(m300.span_m, 0.895 + 21 * 0.0254, abs_tol=1e-3)
    assert math.isclose(zf.span_m, 1.2 + 22 * 0.0254, abs_tol=1e-3)
    # the small quad: 350 mm wheelbase, 9.45-inch propellers (Phantom 4-class)
    assert np.allclose(np.hypot(*mini.rotor_positions[:, :2].T), 0.175, atol=1e-5)
    assert math.isclose(mini.span_m, 0.35 + 9.45 * 0.0254, abs_tol=1e-2)
    for af in (m300, zf, octo, mini):
        # every layout is torque-balanced in hover: as many CCW as CW rotors
        assert af.rotor_spin.sum() == 0
        # the documented design rule: hover at 50-60 % of the maximum rotor speed
        assert 0.5 <= af.hover_omega / af.omega_max <= 0.61
        assert af.inertia.shape == (3, 3) and af.rotor_positions.shape == (af.n_rotors, 3)


def test_pybullet_body_has_the_toml_mass_inertia_and_no_link_damping():
    with World(WorldConfig(ground_plane=False)) as w:
        for name in SHIPPED:
            v = Vehicle(w, name, name, (0.0, 0.0, 10.0))
            info = pb.getDynamicsInfo(v.body_id, -1, physicsClientId=w.client)
            assert math.isclose(info[0], v.airframe.mass, rel_tol=1e-9)
            assert np.allclose(info[2], np.diag(v.airframe.inertia), rtol=1e-9)
            assert np.allclose(info[3], 0.0)  # inertial origin = body origin = CoM
            assert w.owner_of(v.body_id) == name


def _copy_airframe(tmp_path, name="m300"):
    for ext in (".toml", ".urdf"):
        shutil.copy(AIRFRAMES_DIR / f"{name}{ext}", tmp_path / f"{name}{ext}")
    return tmp_path / f"{name}.toml"


@pytest.mark.parametrize(
    ("old", "new", "words"),
    [
        ("spin = [-1, 1, -1, 1]", "spin = [-1, 1, -1, 2]", ["spin", "+1 or -1"]),
        ("spin = [-1, 1, -1, 1]", "spin = [-1, 1, -1]", ["spin", "3 values for 4 rotors"]),
        ("kf = 2.51e-4", "kf = -2.51e-4", ["kf", "> 0"]),
        ("kf = 2.51e-4", "", ["missing required key 'kf'"]),
        ('kind = "quadrotor"', 'kind = "blimp"', ["kind"]),
        ("mass = 6.978", 'mass = "heavy"', ["body.mass", "expected a number"]),
        ("omega_max = 475.0", "omega_max = 475.0\nomega_min = 3.0", ["unknown key", "omega_min"]),
        ("inertia = [0.2, 0.2, 0.35]", "inertia = [0.1, 0.1, 0.35]", ["triangle"]),
        ('urdf = "m300.urdf"', 'urdf = "nope.urdf"', ["nope.urdf", "not found", "urdf"]),
    ],
)
def test_bad_airframe_file_raises_asset_error_naming_file_and_key(tmp_path, old, new, words):
    path = _copy_airframe(tmp_path)
    text = path.read_text()
    assert old in text
    path.write_text(text.replace(old, new))
    with pytest.raises(AssetError) as exc:
        load_airframe(path)
    msg = str(exc.value)
    assert "m300" in msg
    for word in words:
        assert word in msg


@pytest.mark.parametrize(
    ("old", "new", "words"),
    [
        ('<mass value="6.978"/>', '<mass value="7.5"/>', ["inertial/mass", "body.mass"]),
        ('izz="0.35"', 'izz="0.5"', ["inertial/inertia"]),
        ('<visual name="rotor_2"><origin xyz="-0.31643 -0.31643 0.06"',
         '<visual name="rotor_2"><origin xyz="-0.31643 -0.2 0.06"', ["rotor_2", "positions[2]"]),
        ("<robot", "<robot <<", ["not valid XML"]),
    ],
)
def test_urdf_that_disagrees_with_the_toml_is_rejected(tmp_path, old, new, words):
    path = _copy_airframe(tmp_path)
    urdf = path.with_suffix(".urdf")
    text = urdf.read_text()
    assert old in text
    urdf.write_text(text.replace(old, new, 1))
    with pytest.raises(AssetError) as exc:
        load_airframe(path)
    assert "m300.urdf" in str(exc.value)
    for word in words:
        assert word in str(exc.value)


def test_missing_airframe_names_the_file():
    with pytest.raises(AssetError, match=r"no_such_frame\.toml"):
        load_airframe("no_such_frame")


def test_committed_urdfs_are_what_the_generator_writes_from_the_tomls():
    """The URDFs are generated from the TOMLs (generate_urdf.py): no hand edits drift apart."""
    import importlib.util

    spec = importlib.util.spec_from_file_location("generate_urdf",
                                                  AIRFRAMES_DIR / "generate_urdf.py")
    gen = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(gen)
    for name in SHIPPED:
        toml = AIRFRAMES_DIR / f"{name}.toml"
        assert gen.urdf_text(toml) == toml.with_suffix(".urdf").read_text(), name
