# PAL Robotics Talos (about 90 kg, 38 velocity DoF) from the installed example-robot-data.
name: talos
urdf: talos_data/robots/talos_reduced.urdf   # relative to example-robot-data's robots folder
srdf: talos_data/srdf/talos.srdf
srdf_posture: half_sitting
swing_clearance: 0.05          # [m] free foot lifted above its reference placement
end_effectors:
  left_foot:
    frame: left_sole_link      # URDF frame: Z up out of the sole, X to the toes
    half_length: 0.10          # [m] along X
    half_width: 0.065          # [m] along Y
  right_foot:
    frame: right_sole_link
    half_length: 0.10
    half_width: 0.065
  # Talos has a gripper, no palm: the palm contact is the outer side of the closed gripper
  # (bracing against a wall beside the robot), declared on the gripper frame.
  left_palm:
    frame: left_palm
    parent: gripper_left_base_link
    offset_xyz: [0.0, 0.07, -0.10]   # [m] in the parent frame: outer side, at the fingers
    normal_axis: "-y"          # contact normal points from the wall into the hand
    forward_axis: "-z"         # X along the fingers
    half_length: 0.04
    half_width: 0.03
  right_palm:                  # the right gripper frame mirrors the left one (Y outward)
    frame: right_palm
    parent: gripper_right_base_link
    offset_xyz: [0.0, 0.07, -0.10]
    normal_axis: "-y"
    forward_axis: "-z"
    half_length: 0.04
    half_width: 0.03
limits:
  angular_momentum_max: [5.0, 5.0, 3.0]   # [kg m^2/s] per axis of the standing sole's heading frame
  com_lower_in_foot: [-0.30, -0.30, 0.70] # [m] CoM box in a standing sole's heading frame
  com_upper_in_foot: [0.30, 0.30, 0.90]  # the knee stays bent below 0.90 m
  position_margin: 0.0                    # [rad] kept inside URDF joint limits
  torque_scale: 1.0                       # [-] fraction of URDF effort limits allowed
  velocity_scale: 1.0                     # [-] fraction of URDF joint velocity limits allowed
reach:                           # measured by cap-reach (static kinematics), [m]
  com_lower_in_foot: [-0.237, -0.311, 0.595]  # CoM box a sole holds
  com_upper_in_foot: [0.298, 0.161, 0.927]
  foot_forward: [-0.500, 0.500]       # free sole offset, forward
  foot_lateral: [0.050, 0.693]       # free sole offset, to its side
  palm_distance: [0.350, 0.850]      # palm contact from the shoulder
  # reachable palm fan, left arm, stance sole's heading frame (right arm: mirror):
  # [elevation_deg (up), azimuth_deg (toward the arm's side), near_m, far_m]
  palm_rays:
    - [-80.0, 0.0, 0.450, 0.850]
    - [-80.0, 15.0, 0.450, 0.850]
    - [-80.0, 30.0, 0.400, 0.850]
    - [-80.0, 45.0, 0.400, 0.850]
    - [-80.0, 60.0, 0.400, 0.850]
    - [-80.0, 75.0, 0.400, 0.850]
    - [-80.0, 90.0, 0.400, 0.850]
    - [-80.0, 105.0, 0.400, 0.850]
    - [-80.0, 120.0, 0.400, 0.850]
    - [-72.5, 0.0, 0.450, 0.850]
    - [-72.5, 15.0, 0.400, 0.850]
    - [-72.5, 30.0, 0.400, 0.850]
    - [-72.5, 45.0, 0.400, 0.850]
    - [-72.5, 60.0, 0.400, 0.850]
    - [-72.5, 75.0, 0.400, 0.850]
    - [-72.5, 90.0, 0.400, 0.850]
    - [-72.5, 105.0, 0.400, 0.850]
    - [-72.5, 120.0, 0.400, 0.850]
    - [-65.0, 0.0, 0.450, 0.850]
    - [-65.0, 15.0, 0.400, 0.850]
    - [-65.0, 30.0, 0.400, 0.850]
    - [-65.0, 45.0, 0.400, 0.850]
    - [-65.0, 60.0, 0.400, 0.850]
    - [-65.0, 75.0, 0.400, 0.850]
    - [-65.0, 90.0, 0.400, 0.850]
    - [-65.0, 105.0, 0.350, 0.850]
    - [-65.0, 120.0, 0.400, 0.850]
    - [-57.5, 0.0, 0.450, 0.850]
    - [-57.5, 15.0, 0.400, 0.850]
    - [-57.5, 30.0, 0.400, 0.850]
    - [-57.5, 45.0, 0.400, 0.850]
    - [-57.5, 60.0, 0.400, 0.850]
    - [-57.5, 75.0, 0.400, 0.850]
    - [-57.5, 90.0, 0.400, 0.850]
    - [-57.5, 105.0, 0.400, 0.850]
    - [-57.5, 120.0, 0.400, 0.850]
    - [-50.0, 0.0, 0.450, 0.850]
    - [-50.0, 15.0, 0.450, 0.850]
    - [-50.0, 30.0, 0.450, 0.850]
    - [-50.0, 45.0, 0.450, 0.850]
    - [-50.0, 60.0, 0.450, 0.850]
    - [-50.0, 75.0, 0.450, 0.850]
    - [-50.0, 90.0, 0.400, 0.850]
    - [-50.0, 105.0, 0.450, 0.850]
    - [-50.0, 120.0, 0.450, 0.850]
    - [-42.5, 0.0, 0.500, 0.850]
    - [-42.5, 15.0, 0.500, 0.850]
    - [-42.5, 30.0, 0.450, 0.850]
    - [-42.5, 45.0, 0.450, 0.850]
    - [-42.5, 60.0, 0.500, 0.850]
    - [-42.5, 75.0, 0.450, 0.850]
    - [-42.5, 90.0, 0.400, 0.850]
    - [-42.5, 105.0, 0.500, 0.850]
    - [-42.5, 120.0, 0.500, 0.850]
    - [-35.0, 0.0, 0.550, 0.850]
    - [-35.0, 15.0, 0.550, 0.850]
    - [-35.0, 30.0, 0.550, 0.850]
    - [-35.0, 45.0, 0.550, 0.850]
    - [-35.0, 60.0, 0.550, 0.850]
    - [-35.0, 75.0, 0.550, 0.850]
    - [-35.0, 90.0, 0.500, 0.850]
    - [-35.0, 105.0, 0.550, 0.850]
    - [-35.0, 120.0, 0.550, 0.850]
    - [-27.5, 0.0, 0.700, 0.850]
    - [-27.5, 15.0, 0.700, 0.850]
    - [-27.5, 30.0, 0.700, 0.850]
    - [-27.5, 45.0, 0.700, 0.850]
    - [-27.5, 60.0, 0.750, 0.850]
    - [-27.5, 75.0, 0.750, 0.850]
    - [-27.5, 90.0, 0.750, 0.850]
    - [-27.5, 105.0, 0.800, 0.850]
    - [-27.5, 120.0, 0.750, 0.850]
