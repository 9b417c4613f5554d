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
  angular_momentum_max: [5.0, 5.0, 3.0]   # [kg m^2/s] per world axis
  com_lower_in_foot: [-0.30, -0.30, 0.70] # [m] CoM box in a standing sole's heading frame
  com_upper_in_foot: [0.30, 0.30, 0.90]  # the knee stays bent below 0.90 m
  position_margin: 0.0                    # [rad] kept inside URDF joint limits
  torque_scale: 1.0                       # [-] fraction of URDF effort limits allowed
reach:                           # measured by cap-reach (static kinematics), [m]
  com_lower_in_foot: [-0.237, -0.311, 0.595]  # CoM box a sole holds
  com_upper_in_foot: [0.298, 0.161, 0.927]
  foot_forward: [-0.500, 0.500]       # free sole offset, forward
  foot_lateral: [0.050, 0.693]       # free sole offset, to its side
  palm_distance: [0.150, 0.900]      # palm contact from the shoulder
