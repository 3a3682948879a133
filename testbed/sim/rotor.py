"""Motor/rotor model of a multirotor: first-order motor lag, saturation, quadratic thrust and drag.

Rotor i turns at ``omega_i`` (rad/s). It follows its command with a first-order lag of time
constant ``tau`` (s), discretised exactly for a command held over the step:
``omega <- omega + (1 - exp(-dt / tau)) * (omega_cmd - omega)``. Commands are clipped to
``[0, omega_limit_i]`` first, where ``omega_limit_i = omega_max * limit_factor_i`` (a weakened
motor has a factor < 1). Thrust ``efficiency_i * kf * omega**2`` (N) acts along body +z at the
rotor, where ``efficiency_i`` (default 1) is a fault-injection factor for a rotor that makes less
thrust than the airframe's ``kf`` says (a chipped or badly mounted propeller); the controller and
mixer are not told about it. The reaction yaw torque on the body is ``-spin * km * omega**2``
(N·m about body z; +1 spin = CCW from above), unaffected by the efficiency factor (assumption: the
fault removes lift, not drag; a damaged propeller's torque coefficient is not modelled).
Gyroscopic and blade-flapping effects are not modelled.
"""

from __future__ import annotations

import math

import numpy as np

from testbed.errors import ConfigError


class RotorBank:
    """The N rotors of one vehicle. Arrays are (N,); rates in rad/s, thrusts in N, torques N·m."""

    def __init__(self, spin: np.ndarray, kf: float, km: float, tau: float, omega_max: float,
                 omega0: float = 0.0):
        self.spin = np.asarray(spin, dtype=float)
        self.n = int(self.spin.shape[0])
        self.kf, self.km = float(kf), float(km)
        self.tau, self.omega_max = float(tau), float(omega_max)
        self.limit_factor = np.ones(self.n)
        self.efficiency = np.ones(self.n)
        self.omega = np.full(self.n, float(omega0))
        self.command = self.omega.copy()
        self._alpha_dt = -1.0
        self._alpha = 0.0

    @property
    def omega_limit(self) -> np.ndarray:
        """(N,) rad/s: the current maximum speed of each rotor."""
        return self.omega_max * self.limit_factor

    def set_limit(self, i: int, factor: float) -> None:
        """Scale rotor ``i``'s maximum speed by ``factor`` in [0, 1] (0.7 = 30 % less)."""
        if not 0 <= int(i) < self.n:
            raise ConfigError(f"rotor index {i} out of range 0..{self.n - 1}")
        if not 0.0 <= float(factor) <= 1.0:
            raise ConfigError(f"rotor limit factor must be in [0, 1], got {factor}")
        self.limit_factor[int(i)] = float(factor)

    def set_efficiency(self, i: int, factor: float) -> None:
        """Scale rotor ``i``'s thrust coefficient by ``factor`` in (0, 1] (0.7 = 30 % less thrust
        at the same speed); 1 restores it. Nothing else (limits, commands) changes."""
        if not 0 <= int(i) < self.n:
            raise ConfigError(f"rotor index {i} out of range 0..{self.n - 1}")
        if not 0.0 < float(factor) <= 1.0:
            raise ConfigError(f"rotor efficiency factor must be in (0, 1], got {factor}")
        self.efficiency[int(i)] = float(factor)

    def set_command(self, omega_cmd: np.ndarray) -> None:
        """Set the (N,) speed command (rad/s); it is clipped to ``[0, omega_limit]``."""
        self.command = np.clip(omega_cmd, 0.0, self.omega_limit)

    def advance(self, dt: float) -> None:
        """Move the rotor speeds toward the command over ``dt`` seconds (exact first-order lag)."""
        if dt != self._alpha_dt:
            self._alpha_dt = dt
            self._alpha = 1.0 - math.exp(-dt / self.tau)
        self.omega += self._alpha * (self.command - self.omega)
        np.minimum(self.omega, self.omega_limit, out=self.omega)

    def thrusts(self) -> np.ndarray:
        """(N,) thrust of each rotor in N along body +z."""
        return self.kf * self.efficiency * self.omega**2

    def yaw_torque(self) -> float:
        """Summed reaction torque about body z (N·m)."""
        return float(-self.km * np.dot(self.spin, self.omega**2))
