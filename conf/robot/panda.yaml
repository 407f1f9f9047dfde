# Franka Emika Panda, 7 arm joints, fingers locked. Files are looked up in
# example-robot-data's robots/ folder, unless absolute or found from the working
# directory or this checkout.
name: panda
urdf: panda_description/urdf/panda.urdf
srdf: panda_description/srdf/panda.srdf
ee_frame: panda_hand_tcp
locked_joints:           # joint name -> fixed value (m or rad)
  panda_finger_joint1: 0.0
  panda_finger_joint2: 0.0
latent_dim: 2            # K >= nq - 6; the paper's Fig. 2 uses 2
package_dirs: []          # folders that hold the packages its package:// paths name (or a
                          # package itself); ROS_PACKAGE_PATH is searched too (README: Robots)
continuous_range: null    # [lower, upper] rad for every continuous joint (null: [-pi, pi])
joint_limits: {}          # joint: [lower, upper] (rad or m), narrowing the URDF's range
