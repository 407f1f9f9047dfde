# PAL TIAGo without its hand: a torso lift (prismatic, 0-0.35 m) and 7 arm joints; the
# wheels (continuous) and the head are locked. No SRDF: the disabled collision pairs are
# computed (pipeline/kinematics/srdf.py), cached by the URDF's digest, and
# written beside the babbled shards (data/babble/robot.srdf).
name: tiago
urdf: tiago_description/robots/tiago_no_hand.urdf
srdf: null
ee_frame: arm_tool_link
locked_joints:
  wheel_left_joint: 0.0
  wheel_right_joint: 0.0
  head_1_joint: 0.0
  head_2_joint: 0.0
latent_dim: 2            # K >= nq - 6 = 2
package_dirs: []
continuous_range: null
joint_limits: {}
