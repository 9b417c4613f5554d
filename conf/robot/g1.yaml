# Unitree G1 (29 DoF, about 33 kg) from the installed example-robot-data. It has no sole frame
# and no SRDF posture: both are declared here.
name: g1
urdf: g1_description/urdf/g1_29dof_rev_1_0.urdf
srdf: null
srdf_posture: null
swing_clearance: 0.04          # [m]
posture:                       # [rad] a knees-bent standing posture
  left_hip_pitch_joint: -0.312
  left_knee_joint: 0.669
  left_ankle_pitch_joint: -0.363
  right_hip_pitch_joint: -0.312
  right_knee_joint: 0.669
  right_ankle_pitch_joint: -0.363
  left_shoulder_roll_joint: 0.2
  right_shoulder_roll_joint: -0.2
  left_elbow_joint: 0.8
  right_elbow_joint: 0.8
end_effectors:
  left_foot:
    frame: left_sole
    parent: left_ankle_roll_link
    offset_xyz: [0.035, 0.0, -0.035]   # [m] centre of the four collision spheres' contact points
    normal_axis: "+z"
    forward_axis: "+x"
    half_length: 0.085
    half_width: 0.025
  right_foot:
    frame: right_sole
    parent: right_ankle_roll_link
    offset_xyz: [0.035, 0.0, -0.035]
    normal_axis: "+z"
    forward_axis: "+x"
    half_length: 0.085
    half_width: 0.025
  left_palm:
    frame: left_palm
    parent: left_rubber_hand
    offset_xyz: [0.03, 0.0, 0.0]
    normal_axis: "-x"                # the fist's front face; normal back along the forearm
    forward_axis: "+z"
    half_length: 0.025
    half_width: 0.025
  right_palm:
    frame: right_palm
    parent: right_rubber_hand
    offset_xyz: [0.03, 0.0, 0.0]
    normal_axis: "-x"
    forward_axis: "+z"
    half_length: 0.025
    half_width: 0.025
limits:
  angular_momentum_max: [1.5, 1.5, 1.0]   # [kg m^2/s]
  com_lower_in_foot: [-0.20, -0.20, 0.40]
  com_upper_in_foot: [0.20, 0.20, 0.70]
  position_margin: 0.0
  torque_scale: 1.0
reach:                           # measured by cap-reach (static kinematics), [m]
  com_lower_in_foot: [-0.211, -0.264, 0.473]  # CoM box a sole holds
  com_upper_in_foot: [0.216, 0.084, 0.716]
  foot_forward: [-0.400, 0.400]       # free sole offset, forward
  foot_lateral: [0.050, 0.532]       # free sole offset, to its side
  palm_distance: [0.150, 0.800]      # palm contact from the shoulder
