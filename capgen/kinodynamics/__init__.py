"""The iterative kino-dynamic optimiser: contact schedules, the centroidal SQP, whole-body
kinematics, inverse dynamics and the consensus loop that ties them together."""

from capgen.kinodynamics.centroidal_problem import CentroidalSettings, build_centroidal_qp
from capgen.kinodynamics.centroidal_qp import (
    QP_BACKENDS,
    CentroidalSolution,
    QPWorkspace,
    solve_centroidal,
)
from capgen.kinodynamics.centroidal_state import CentroidalState, CentroidalTrajectory
from capgen.kinodynamics.contacts import ContactPhase, ContactSchedule
from capgen.kinodynamics.optimizer import (
    REASONS,
    KinoDynamicOptimizer,
    KinoDynamicResult,
    KinoDynamicSettings,
)
from capgen.kinodynamics.whole_body import KinematicsSettings, WholeBodyTrajectory

__all__ = [
    "QP_BACKENDS",
    "REASONS",
    "CentroidalSettings",
    "CentroidalSolution",
    "CentroidalState",
    "CentroidalTrajectory",
    "ContactPhase",
    "ContactSchedule",
    "KinematicsSettings",
    "KinoDynamicOptimizer",
    "KinoDynamicResult",
    "KinoDynamicSettings",
    "QPWorkspace",
    "WholeBodyTrajectory",
    "build_centroidal_qp",
    "solve_centroidal",
]
