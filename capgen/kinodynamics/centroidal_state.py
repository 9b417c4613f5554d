"""Centroidal states and trajectories (SI units, world frame, momenta about the CoM)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from capgen.geometry import FloatArray, cross

#: Gravity in the world [m/s^2].
GRAVITY: FloatArray = np.array([0.0, 0.0, -9.81])


@dataclass(frozen=True)
class CentroidalState:
    """CoM position [m], linear momentum [kg m/s] and angular momentum about the CoM [kg m^2/s]."""

    com: FloatArray
    linear_momentum: FloatArray
    angular_momentum: FloatArray

    def as_array(self) -> FloatArray:
        """``[r, l, k]`` as one (9,) array."""
        return np.concatenate([self.com, self.linear_momentum, self.angular_momentum])


@dataclass(frozen=True)
class CentroidalTrajectory:
    """Knot values of a centroidal motion.

    Attributes:
        times: (N+1,) knot times [s].
        com: (N+1, 3) CoM positions [m].
        linear_momentum: (N+1, 3) [kg m/s].
        angular_momentum: (N+1, 3) about the CoM [kg m^2/s].
        forces: (N+1, n_contacts, 4, 3) corner forces in the world [N], zero where inactive.
        corners: (n_contacts, 4, 3) corner positions in the world [m].
        mass: Robot mass [kg].
    """

    times: FloatArray
    com: FloatArray
    linear_momentum: FloatArray
    angular_momentum: FloatArray
    forces: FloatArray
    corners: FloatArray
    mass: float

    @property
    def dt(self) -> float:
        """Knot spacing [s]."""
        return float(self.times[1] - self.times[0])

    def interval_torques(self) -> FloatArray:
        """(N+1, 3) torque about the CoM averaged over each interval [N m], exact for forces
        held over the interval: ``sum_c (p_c - r_i) x f_c - (dt/2 l_i/m + dt^2/6 g) x F_i``,
        so that ``k_{i+1} = k_i + dt * torque_i`` (the last row is the rate at the end)."""
        levers = self.corners[None, :, :, :] - self.com[:, None, None, :]
        corner_torque = cross(levers, self.forces).sum(axis=(1, 2))
        drift = 0.5 * self.dt * self.linear_momentum / self.mass + self.dt**2 / 6.0 * GRAVITY
        return np.asarray(corner_torque - cross(drift, self.forces.sum(axis=(1, 2))))
