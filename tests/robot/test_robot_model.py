"""The built models match what the URDFs say (mass, frames, posture)."""

from __future__ import annotations

import numpy as np

from capgen.robot import RobotModel


def test_talos_mass_and_dimensions(talos: RobotModel) -> None:
    assert 85.0 < talos.mass < 95.0
    assert talos.nv == 38


def test_talos_soles_are_level_and_symmetric(talos: RobotModel) -> None:
    q = talos.q_reference
    left = talos.frame_placement(q, "left_foot")
    right = talos.frame_placement(q, "right_foot")
    assert np.allclose(left.rotation[:, 2], [0, 0, 1], atol=1e-2)
    assert abs(left.translation[1] + right.translation[1]) < 2e-3
    com = talos.com(q)
    assert 0.85 < com[2] - left.translation[2] < 0.90  # half-sitting CoM height


def test_declared_palm_frames_mirror_each_other(talos: RobotModel) -> None:
    q = talos.q_reference
    left = talos.frame_placement(q, "left_palm")
    right = talos.frame_placement(q, "right_palm")
    mirror = np.diag([1.0, -1.0, 1.0])
    assert np.allclose(mirror @ left.translation, right.translation, atol=5e-3)
    # contact normals and forward axes reflect into each other
    assert np.allclose(mirror @ left.rotation[:, 2], right.rotation[:, 2], atol=2e-2)
    assert np.allclose(mirror @ left.rotation[:, 0], right.rotation[:, 0], atol=2e-2)


def test_g1_declares_soles_and_posture(g1: RobotModel) -> None:
    q = g1.q_reference
    sole = g1.frame_placement(q, "left_foot")
    assert np.allclose(sole.rotation[:, 2], [0, 0, 1], atol=3e-2)
    height = g1.com(q)[2] - sole.translation[2]
    assert 0.45 < height < 0.75
    assert 30.0 < g1.mass < 40.0
