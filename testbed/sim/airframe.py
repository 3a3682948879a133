"""Airframes from asset files: a parameter TOML plus a URDF, loaded into a frozen :class:`Airframe`.

Each airframe lives in ``assets/airframes/<name>.toml`` and names its URDF (geometry and colours
for rendering, a collision shape, and the inertial block). The TOML is the source of truth for the
physics; the URDF's inertial block must agree with it: :func:`load_airframe` checks the URDF mass,
diagonal inertia and inertial origin (which must be the body origin, so the body frame is the
centre-of-mass frame the forces are applied in) against the TOML, and that the URDF has one
``rotor_<i>`` visual disc per rotor at the TOML rotor position (the camera and detector see the
rotors where the physics applies their thrust). A missing or invalid file raises
:class:`~testbed.errors.AssetError` naming the file and the key.

Frames and units: body FLU (x forward, y left, z up), SI units; angles in degrees only inside the
TOML (``*_deg`` keys), radians in the dataclasses.

Rotor convention: ``spin = +1`` means the propeller turns counter-clockwise seen from above (its
angular velocity points along body +z). The air drag on such a propeller is balanced by the motor,
whose reaction on the body is a yaw torque along -z: ``tau_z,i = -spin_i * km * omega_i**2``.
"""

from __future__ import annotations

import dataclasses
import math
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np

from testbed.errors import AssetError, ConfigError
from testbed.io.config import from_mapping, load_toml
from testbed.io.paths import AIRFRAMES_DIR

KINDS = ("quadrotor", "hexacopter", "octocopter", "multirotor")


# -- TOML sections (typed, validated by testbed.io.config.from_mapping) ----------------------------
@dataclasses.dataclass(frozen=True)
class _BodySection:
    mass: float  # kg
    inertia: tuple[float, float, float]  # principal moments Ixx, Iyy, Izz about the CoM, kg·m²

    def __post_init__(self) -> None:
        if not self.mass > 0:
            raise ConfigError(f"body.mass must be > 0, got {self.mass}")
        ixx, iyy, izz = self.inertia
        if min(self.inertia) <= 0:
            raise ConfigError(f"body.inertia must be positive, got {self.inertia}")
        # triangle inequality of a physical rigid body's principal moments
        if ixx + iyy < izz or iyy + izz < ixx or izz + ixx < iyy:
            raise ConfigError(f"body.inertia {self.inertia} violates the triangle inequality")


@dataclasses.dataclass(frozen=True)
class _RotorSection:
    positions: tuple[tuple[float, float, float], ...]  # (N, 3) m, body FLU
    spin: tuple[int, ...]  # (N,) +1 CCW seen from above, -1 CW
    kf: float  # N/(rad/s)²
    km: float  # N·m/(rad/s)²
    motor_tau: float  # s, first-order lag time constant
    omega_max: float  # rad/s

    def __post_init__(self) -> None:
        n = len(self.positions)
        if n < 4:
            raise ConfigError(f"rotors.positions: need at least 4 rotors, got {n}")
        if len(self.spin) != n:
            raise ConfigError(f"rotors.spin: {len(self.spin)} values for {n} rotors")
        if any(s not in (-1, 1) for s in self.spin):
            raise ConfigError(f"rotors.spin: every value must be +1 or -1, got {self.spin}")
        for key in ("kf", "km", "motor_tau", "omega_max"):
            if not getattr(self, key) > 0:
                raise ConfigError(f"rotors.{key} must be > 0, got {getattr(self, key)}")


@dataclasses.dataclass(frozen=True)
class _DragSection:
    linear: tuple[float, float, float]  # N/(m/s) along body x, y, z

    def __post_init__(self) -> None:
        if min(self.linear) < 0:
            raise ConfigError(f"drag.linear must be >= 0, got {self.linear}")


@dataclasses.dataclass(frozen=True)
class Geometry:
    """Rendering and contact geometry of the URDF (m); no effect on the flight physics.

    ``assets/airframes/generate_urdf.py`` writes the URDF from these values and the TOML's rotor
    positions, mass and inertia.
    """

    body_half_extents: tuple[float, float, float] = (0.17, 0.12, 0.08)  # central box, m
    arm_radius: float = 0.018  # m
    prop_diameter: float = 0.5334  # m (propeller disc of each rotor)
    motor_radius: float = 0.035  # m
    gear_height: float = 0.30  # m, skids this far below the CoM
    gear_half_width: float = 0.22  # m, skids at y = ±this

    def __post_init__(self) -> None:
        vals = (*self.body_half_extents, self.arm_radius, self.prop_diameter, self.motor_radius,
                self.gear_height, self.gear_half_width)
        if min(vals) <= 0:
            raise ConfigError(f"geometry: every size must be > 0, got {vals}")
        if self.gear_height <= self.body_half_extents[2]:
            raise ConfigError("geometry.gear_height must exceed the body's half height")


@dataclasses.dataclass(frozen=True)
class ControlGains:
    """Gains and limits of the cascaded controller (see :mod:`testbed.sim.control`).

    Per-axis triples are (x, y, z) in the world frame for the position and velocity loops and
    (roll, pitch, yaw) about body axes for the attitude and rate loops.
    """

    control_hz: float = 240.0  # rate of the whole cascade, Hz (a divisor of the physics rate)
    pos_p: tuple[float, float, float] = (0.6, 0.6, 1.0)  # 1/s: velocity per metre of error
    vel_p: tuple[float, float, float] = (1.6, 1.6, 3.0)  # 1/s: acceleration per m/s of error
    vel_i: tuple[float, float, float] = (0.05, 0.05, 0.3)  # 1/s²
    vel_i_limit: float = 2.0  # m/s², clamp of each integral term (anti-windup)
    att_p: tuple[float, float, float] = (3.0, 3.0, 1.5)  # 1/s: body rate per rad of error
    rate_p: tuple[float, float, float] = (8.0, 8.0, 3.0)  # 1/s: angular accel per rad/s error
    max_tilt: float = math.radians(35.0)  # rad
    max_rate: tuple[float, float, float] = (math.radians(150), math.radians(150), math.radians(60))
    max_speed_xy: float = 15.0  # m/s, clamp of the position-loop velocity correction
    max_speed_z: float = 5.0  # m/s

    def __post_init__(self) -> None:
        if not self.control_hz > 0:
            raise ConfigError(f"control.control_hz must be > 0, got {self.control_hz}")
        for key in ("pos_p", "vel_p", "att_p", "rate_p", "max_rate"):
            if min(getattr(self, key)) <= 0:
                raise ConfigError(f"control.{key} must be > 0, got {getattr(self, key)}")
        if min(self.vel_i) < 0 or self.vel_i_limit < 0:
            raise ConfigError("control.vel_i and control.vel_i_limit must be >= 0")
        if not 0 < self.max_tilt < math.pi / 2:
            deg = math.degrees(self.max_tilt)
            raise ConfigError(f"control.max_tilt_deg must be in (0, 90), got {deg}")
        if not (self.max_speed_xy > 0 and self.max_speed_z > 0):
            raise ConfigError("control.max_speed_xy and control.max_speed_z must be > 0")


@dataclasses.dataclass(frozen=True)
class _ControlSection:
    """The TOML form of :class:`ControlGains` (angles in degrees)."""

    control_hz: float = 240.0
    pos_p: tuple[float, float, float] = ControlGains.pos_p
    vel_p: tuple[float, float, float] = ControlGains.vel_p
    vel_i: tuple[float, float, float] = ControlGains.vel_i
    vel_i_limit: float = ControlGains.vel_i_limit
    att_p: tuple[float, float, float] = ControlGains.att_p
    rate_p: tuple[float, float, float] = ControlGains.rate_p
    max_tilt_deg: float = 35.0
    max_rate_deg_s: tuple[float, float, float] = (150.0, 150.0, 60.0)
    max_speed_xy: float = ControlGains.max_speed_xy
    max_speed_z: float = ControlGains.max_speed_z

    def gains(self) -> ControlGains:
        d = dataclasses.asdict(self)
        d["max_tilt"] = math.radians(d.pop("max_tilt_deg"))
        d["max_rate"] = tuple(math.radians(v) for v in d.pop("max_rate_deg_s"))
        return ControlGains(**d)


@dataclasses.dataclass(frozen=True)
class _AirframeFile:
    name: str
    kind: str
    urdf: str  # path relative to the TOML file
    colour: tuple[float, float, float, float]  # RGBA in [0, 1]
    span_m: float  # tip-to-tip span including propellers, m
    description: str = ""
    body: _BodySection | None = None
    rotors: _RotorSection | None = None
    drag: _DragSection = _DragSection((0.0, 0.0, 0.0))
    control: _ControlSection = _ControlSection()
    geometry: Geometry = Geometry()

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise ConfigError(f"kind must be one of {KINDS}, got {self.kind!r}")
        if any(not 0 <= c <= 1 for c in self.colour):
            raise ConfigError(f"colour must be RGBA in [0, 1], got {self.colour}")
        if not self.span_m > 0:
            raise ConfigError(f"span_m must be > 0, got {self.span_m}")
        if self.body is None:
            raise ConfigError("missing required table [body]")
        if self.rotors is None:
            raise ConfigError("missing required table [rotors]")


# -- the public record --------------------------------------------------------------------------
def _frozen(a: np.ndarray) -> np.ndarray:
    # a private float copy; left writeable because scipy's Rotation.apply rejects read-only arrays
    return np.array(a, dtype=float)


@dataclasses.dataclass(frozen=True, eq=False)
class Airframe:
    """A multirotor's physical and control parameters (SI units, body FLU).

    Treat the arrays as read-only. ``rotor_positions`` (N, 3) m, ``rotor_spin`` (N,) ±1
    (+1 = CCW seen from above), ``inertia`` (3, 3) kg·m² about the centre of mass, ``drag``
    (3,) N/(m/s) along body axes. Thrust of rotor i is ``kf * omega_i**2`` along body +z, its
    yaw torque ``-spin_i * km * omega_i**2`` about body z; rotor speeds follow their commands
    with a first-order lag of time constant ``motor_tau`` (s) and saturate at ``omega_max``
    (rad/s). ``span_m`` is the tip-to-tip span including propellers (m); ``kind`` the class
    label ("quadrotor", "hexacopter", "octocopter"); ``colour`` RGBA in [0, 1]; ``geometry`` the
    URDF's rendering sizes (``geometry.prop_diameter`` m).
    """

    name: str
    kind: str
    colour: tuple[float, float, float, float]
    mass: float
    inertia: np.ndarray
    rotor_positions: np.ndarray
    rotor_spin: np.ndarray
    kf: float
    km: float
    motor_tau: float
    omega_max: float
    drag: np.ndarray
    span_m: float
    urdf_path: Path
    gains: ControlGains
    source_path: Path
    geometry: Geometry
    description: str = ""

    @property
    def n_rotors(self) -> int:
        return int(self.rotor_positions.shape[0])

    @property
    def hover_omega(self) -> float:
        """Rotor speed (rad/s) at which N equal rotors carry the weight at standard gravity."""
        return math.sqrt(self.mass * 9.80665 / (self.n_rotors * self.kf))

    @property
    def max_thrust(self) -> float:
        """Total thrust (N) with every rotor at ``omega_max``."""
        return self.n_rotors * self.kf * self.omega_max**2


def _resolve(name_or_path: str | Path) -> Path:
    p = Path(name_or_path)
    if p.suffix == ".toml" or p.exists() or len(p.parts) > 1:
        return p
    return AIRFRAMES_DIR / f"{p.name}.toml"


def _urdf_check(urdf: Path, body: _BodySection, rotors: _RotorSection) -> None:
    """Check the URDF's inertial block and rotor visuals against the TOML; raise AssetError."""
    try:
        root = ET.parse(urdf).getroot()
    except FileNotFoundError:
        raise AssetError(f"{urdf}: URDF file not found") from None
    except ET.ParseError as exc:
        raise AssetError(f"{urdf}: not valid XML ({exc})") from None
    links = root.findall("link")
    if len(links) != 1:
        raise AssetError(f"{urdf}: expected one <link> (the rigid body), found {len(links)}")
    link = links[0]
    inertial = link.find("inertial")
    if inertial is None:
        raise AssetError(f"{urdf}: link has no <inertial>")

    def num(elem: ET.Element | None, attr: str, where: str) -> float:
        try:
            return float(elem.get(attr))  # type: ignore[union-attr, arg-type]
        except (AttributeError, TypeError, ValueError):
            raise AssetError(f"{urdf}: {where} needs a numeric {attr!r}") from None

    mass = num(inertial.find("mass"), "value", "inertial/mass")
    if not math.isclose(mass, body.mass, rel_tol=1e-6):
        raise AssetError(f"{urdf}: inertial/mass {mass} differs from TOML body.mass {body.mass}")
    ine = inertial.find("inertia")
    diag = [num(ine, k, "inertial/inertia") for k in ("ixx", "iyy", "izz")]
    off = [num(ine, k, "inertial/inertia") for k in ("ixy", "ixz", "iyz")]
    if not np.allclose(diag, body.inertia, rtol=1e-6) or any(abs(v) > 1e-12 for v in off):
        raise AssetError(
            f"{urdf}: inertial/inertia {diag} (off-diagonal {off}) differs from the TOML "
            f"body.inertia {list(body.inertia)} with zero products of inertia"
        )
    origin = inertial.find("origin")
    if origin is not None:
        xyz = [float(v) for v in origin.get("xyz", "0 0 0").split()]
        rpy = [float(v) for v in origin.get("rpy", "0 0 0").split()]
        if any(abs(v) > 1e-12 for v in xyz + rpy):
            raise AssetError(f"{urdf}: inertial/origin must be zero (body frame = CoM frame)")
    discs = {v.get("name"): v for v in link.findall("visual") if v.get("name", "").startswith(
        "rotor_")}
    for i, pos in enumerate(rotors.positions):
        vis = discs.get(f"rotor_{i}")
        if vis is None:
            raise AssetError(f"{urdf}: no <visual name='rotor_{i}'> for rotor {i}")
        org = vis.find("origin")
        xyz = [float(v) for v in (org.get("xyz", "0 0 0") if org is not None else "0 0 0").split()]
        if not np.allclose(xyz, pos, atol=1e-6):
            raise AssetError(
                f"{urdf}: visual rotor_{i} at {xyz} differs from rotors.positions[{i}] {list(pos)}")
    if len(discs) != len(rotors.positions):
        raise AssetError(f"{urdf}: {len(discs)} rotor visuals for {len(rotors.positions)} rotors")


def load_airframe(name_or_path: str | Path, check_urdf: bool = True) -> Airframe:
    """Load and validate an airframe.

    ``name_or_path``: a bare name (``"m300"``) looks up ``assets/airframes/<name>.toml``; anything
    else is a path to a TOML file. Raises :class:`~testbed.errors.AssetError` naming the file and
    key when a file is missing or a value is invalid. ``check_urdf=False`` skips the URDF checks
    (only for ``assets/airframes/generate_urdf.py``, which writes the URDF from the TOML).
    """
    path = _resolve(name_or_path)
    if not path.is_file():
        raise AssetError(f"{path}: airframe file not found")
    try:
        data = load_toml(path)
        f = from_mapping(_AirframeFile, data, where=str(path))
    except ConfigError as exc:
        msg = str(exc)
        raise AssetError(msg if str(path) in msg else f"{path}: {msg}") from None
    assert f.body is not None and f.rotors is not None  # checked in __post_init__
    urdf = (path.parent / f.urdf).resolve()
    if check_urdf:
        if not urdf.is_file():
            raise AssetError(f"{path}: key 'urdf' names {urdf}, which was not found")
        _urdf_check(urdf, f.body, f.rotors)
    return Airframe(
        name=f.name,
        kind=f.kind,
        colour=f.colour,
        mass=f.body.mass,
        inertia=_frozen(np.diag(f.body.inertia)),
        rotor_positions=_frozen(np.asarray(f.rotors.positions, dtype=float)),
        rotor_spin=_frozen(np.asarray(f.rotors.spin, dtype=float)),
        kf=f.rotors.kf,
        km=f.rotors.km,
        motor_tau=f.rotors.motor_tau,
        omega_max=f.rotors.omega_max,
        drag=_frozen(np.asarray(f.drag.linear, dtype=float)),
        span_m=f.span_m,
        urdf_path=urdf,
        gains=f.control.gains(),
        source_path=path.resolve(),
        geometry=f.geometry,
        description=f.description,
    )


def available_airframes() -> list[str]:
    """Names of the airframes shipped in ``assets/airframes``."""
    return sorted(p.stem for p in AIRFRAMES_DIR.glob("*.toml"))
