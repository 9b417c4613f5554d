"""Centroidal states and trajectories (SI units, world frame, momenta about the CoM)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from capgen.geometry import FloatArray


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
    """

    times: FloatArray
    com: FloatArray
    linear_momentum: FloatArray
    angular_momentum: FloatArray
    forces: FloatArray
    corners: FloatArray

    @property
    def dt(self) -> float:
        """Knot spacing [s]."""
        return float(self.times[1] - self.times[0])
