"""The simulated world: one PyBullet physics client in DIRECT mode, stepped at a fixed rate.

A :class:`World` owns its client (several worlds can live in one process), a ground plane, gravity
and the geodetic origin, and a registry of objects that take part in each physics step (vehicles
apply their rotor forces in ``pre_step``). Time advances only through :meth:`World.step`, so a run
is a pure function of its seed and inputs.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterator
from typing import Protocol

import numpy as np
import pybullet as pb
import pybullet_data

from testbed.errors import ConfigError
from testbed.io.geodesy import GeodeticOrigin


class StepParticipant(Protocol):
    """Something that acts on the physics every step (a vehicle, a disturbance)."""

    name: str

    def pre_step(self, world: World, dt: float) -> None:
        """Called before each physics step: read state, apply forces and torques."""

    def post_step(self, world: World, dt: float) -> None:
        """Called after each physics step: update internal states (e.g. motor lag)."""


@dataclasses.dataclass(frozen=True)
class WorldConfig:
    """Physics settings. 240 Hz is PyBullet's default step and the rate its solver is tuned for."""

    physics_hz: float = 240.0
    gravity: float = 9.80665  # m/s², standard gravity
    ground_plane: bool = True
    solver_iterations: int = 50  # PyBullet default
    origin: GeodeticOrigin = dataclasses.field(default_factory=GeodeticOrigin)

    def __post_init__(self) -> None:
        if not self.physics_hz > 0:
            raise ConfigError(f"world.physics_hz must be > 0, got {self.physics_hz}")
        if not self.gravity >= 0:
            raise ConfigError(f"world.gravity must be >= 0, got {self.gravity}")


class World:
    """A PyBullet DIRECT-mode world with a fixed step.

    Parameters
    ----------
    config:
        Physics settings (step rate, gravity, ground, geodetic origin).
    seed:
        Seeds :attr:`rng`, the generator every random draw of this world comes from.
    """

    def __init__(self, config: WorldConfig | None = None, seed: int = 0):
        self.config = config or WorldConfig()
        self.seed = int(seed)
        self.rng = np.random.default_rng(self.seed)
        self.client = pb.connect(pb.DIRECT)
        self.dt = 1.0 / self.config.physics_hz
        self.step_count = 0
        self._participants: dict[str, StepParticipant] = {}
        self._body_names: dict[int, str] = {}
        pb.resetSimulation(physicsClientId=self.client)
        pb.setPhysicsEngineParameter(
            fixedTimeStep=self.dt,
            numSolverIterations=self.config.solver_iterations,
            deterministicOverlappingPairs=1,
            physicsClientId=self.client,
        )
        pb.setGravity(0.0, 0.0, -self.config.gravity, physicsClientId=self.client)
        self.plane_id: int | None = None
        if self.config.ground_plane:
            pb.setAdditionalSearchPath(pybullet_data.getDataPath(), physicsClientId=self.client)
            self.plane_id = pb.loadURDF("plane.urdf", physicsClientId=self.client)

    # -- time ---------------------------------------------------------------------------------
    @property
    def time(self) -> float:
        """Simulation time in seconds (step count × step length: no float drift)."""
        return self.step_count * self.dt

    def step(self, n: int = 1) -> None:
        """Advance the world by ``n`` fixed steps, letting every participant act each step."""
        for _ in range(int(n)):
            for p in self._participants.values():
                p.pre_step(self, self.dt)
            pb.stepSimulation(physicsClientId=self.client)
            self.step_count += 1
            for p in self._participants.values():
                p.post_step(self, self.dt)

    def run_until(self, t: float) -> None:
        """Step until :attr:`time` ≥ ``t`` (to the nearest step)."""
        n = round(t / self.dt) - self.step_count
        if n > 0:
            self.step(n)

    # -- objects ------------------------------------------------------------------------------
    def add(self, participant: StepParticipant) -> StepParticipant:
        """Register a participant under its unique ``name``."""
        if participant.name in self._participants:
            raise ConfigError(f"world: a participant named {participant.name!r} already exists")
        self._participants[participant.name] = participant
        return participant

    def remove(self, name: str) -> None:
        """Unregister participant ``name`` and remove its bodies from the simulation."""
        p = self._participants.pop(name, None)
        if p is None:
            raise ConfigError(f"world: no participant named {name!r}")
        for body_id, owner in list(self._body_names.items()):
            if owner == name:
                pb.removeBody(body_id, physicsClientId=self.client)
                del self._body_names[body_id]

    def __getitem__(self, name: str) -> StepParticipant:
        try:
            return self._participants[name]
        except KeyError:
            raise ConfigError(f"world: no participant named {name!r}") from None

    def __iter__(self) -> Iterator[StepParticipant]:
        return iter(self._participants.values())

    def __contains__(self, name: object) -> bool:
        return name in self._participants

    def claim_body(self, body_id: int, owner: str) -> None:
        """Record that PyBullet body ``body_id`` belongs to participant ``owner``."""
        self._body_names[body_id] = owner

    def owner_of(self, body_id: int) -> str | None:
        """The participant that owns ``body_id`` (None for the ground or unknown bodies)."""
        return self._body_names.get(body_id)

    # -- lifecycle ----------------------------------------------------------------------------
    def close(self) -> None:
        if self.client is not None and pb.isConnected(self.client):
            pb.disconnect(self.client)
        self.client = None  # type: ignore[assignment]

    def __enter__(self) -> World:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __del__(self) -> None:  # pragma: no cover - best effort
        try:
            self.close()
        except Exception:
            pass
