# Franka Emika Panda, 7 arm joints, fingers locked. Files are looked up in
# example-robot-data's robots/ folder unless absolute.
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
