"""Write an airframe's URDF from its TOML: ``python assets/airframes/generate_urdf.py m300.toml``.

The URDF is one rigid link: the inertial block copies the TOML ``[body]`` (mass, principal
inertia, origin at the CoM), and the visuals draw the ``[geometry]`` sizes: a central box, one arm
cylinder, motor and propeller disc (``rotor_<i>``, at TOML rotor ``i``) per rotor, and two landing
skids. Collision: the body box and two skid boxes. :func:`testbed.sim.airframe.load_airframe` checks
the inertial block and rotor discs against the TOML, and ``tests/test_flight_airframe.py`` checks
that the committed URDFs are exactly what this script writes.
"""

from __future__ import annotations

import math
import sys
from pathlib import Path

from testbed.sim.airframe import load_airframe

_HEADER = """<?xml version="1.0"?>
<!-- {name}: geometry for rendering and contact, written by generate_urdf.py from {name}.toml
     (edit the TOML and rerun it). Physics parameters live in the TOML; the inertial block equals
     its [body] table (checked by testbed.sim.airframe.load_airframe). One rigid link: arms, motors,
     propeller discs (visual rotor_<i> at TOML rotor i) and landing gear are fixed visuals of the
     body. Collision: body box + two skids. -->
"""


def _f(x: float) -> str:
    return f"{x:.6g}"


def urdf_text(toml_path: str | Path) -> str:
    """The URDF (str) for the airframe TOML at ``toml_path``."""
    af = load_airframe(toml_path, check_urdf=False)
    g = af.geometry
    col = " ".join(_f(c) for c in af.colour)
    ixx, iyy, izz = (float(af.inertia[i, i]) for i in range(3))
    bx, by, bz = g.body_half_extents
    box = f'<box size="{_f(2 * bx)} {_f(2 * by)} {_f(2 * bz)}"/>'
    out = [_HEADER.format(name=af.name).rstrip("\n"),
           f'<robot name="{af.name}">',
           f'  <material name="frame"><color rgba="{col}"/></material>',
           '  <material name="prop"><color rgba="0.15 0.15 0.16 0.85"/></material>',
           '  <material name="motor"><color rgba="0.25 0.25 0.27 1"/></material>',
           '  <link name="base">',
           '    <inertial>',
           '      <origin xyz="0 0 0" rpy="0 0 0"/>',
           f'      <mass value="{_f(af.mass)}"/>',
           f'      <inertia ixx="{_f(ixx)}" ixy="0" ixz="0" iyy="{_f(iyy)}" iyz="0" '
           f'izz="{_f(izz)}"/>',
           '    </inertial>',
           f'    <visual name="body"><origin xyz="0 0 0" rpy="0 0 0"/><geometry>{box}</geometry>'
           '<material name="frame"/></visual>']
    for i, (x, y, z) in enumerate(af.rotor_positions.tolist()):
        r, yaw = math.hypot(x, y), math.atan2(y, x)
        pitch = math.pi / 2 - math.atan2(z, r)  # cylinder axis z → along the arm, tilted up
        out += [
            f'    <visual name="arm_{i}"><origin xyz="{_f(x / 2)} {_f(y / 2)} {_f(z / 2)}" '
            f'rpy="0 {_f(pitch)} {_f(yaw)}"/><geometry><cylinder radius="{_f(g.arm_radius)}" '
            f'length="{_f(math.hypot(r, z))}"/></geometry><material name="frame"/></visual>',
            f'    <visual name="motor_{i}"><origin xyz="{_f(x)} {_f(y)} {_f(z - 0.03)}" '
            f'rpy="0 0 0"/><geometry><cylinder radius="{_f(g.motor_radius)}" length="0.06"/>'
            '</geometry><material name="motor"/></visual>',
            f'    <visual name="rotor_{i}"><origin xyz="{_f(x)} {_f(y)} {_f(z)}" rpy="0 0 0"/>'
            f'<geometry><cylinder radius="{_f(g.prop_diameter / 2)}" length="0.008"/>'
            '</geometry><material name="prop"/></visual>',
        ]
    gh, gw = g.gear_height, g.gear_half_width
    skid = 2 * bx + 0.2
    for side, sy in (("left", gw), ("right", -gw)):
        out += [
            f'    <visual name="leg_{side}"><origin xyz="0 {_f(sy / 2)} {_f(-bz - (gh - bz) / 2)}" '
            f'rpy="{_f(math.atan2(sy, gh - bz))} 0 0"/><geometry><cylinder radius="0.012" '
            f'length="{_f(math.hypot(sy, gh - bz))}"/></geometry><material name="frame"/>'
            '</visual>',
            f'    <visual name="skid_{side}"><origin xyz="0 {_f(sy)} {_f(-gh)}" '
            f'rpy="0 {_f(math.pi / 2)} 0"/><geometry><cylinder radius="0.012" '
            f'length="{_f(skid)}"/></geometry><material name="frame"/></visual>',
        ]
    out.append(f'    <collision name="body"><origin xyz="0 0 0" rpy="0 0 0"/><geometry>{box}'
               '</geometry></collision>')
    for side, sy in (("left", gw), ("right", -gw)):
        out.append(f'    <collision name="skid_{side}"><origin xyz="0 {_f(sy)} {_f(-gh)}" '
                   f'rpy="0 0 0"/><geometry><box size="{_f(skid)} 0.03 0.024"/></geometry>'
                   '</collision>')
    out += ['  </link>', '</robot>']
    return "\n".join(out) + "\n"


def main(paths: list[str]) -> None:
    from testbed.io.atomic import write_text

    for p in paths:
        write_text(Path(p).with_suffix(".urdf"), urdf_text(p))
        print(f"wrote {Path(p).with_suffix('.urdf')}")


if __name__ == "__main__":
    main(sys.argv[1:])
