# Universal Robots UR5, 6 joints (no redundancy: a latent of size 1 carries the
# discrete solution branches).
name: ur5
urdf: ur_description/urdf/ur5_robot.urdf
srdf: ur_description/srdf/ur5.srdf
ee_frame: tool0
locked_joints: {}
latent_dim: 1
package_dirs: []          # folders that hold the packages its package:// paths name (or a
                          # package itself); ROS_PACKAGE_PATH is searched too (README: Robots)
continuous_range: null    # [lower, upper] rad for every continuous joint (null: [-pi, pi])
joint_limits: {}          # joint: [lower, upper] (rad or m), narrowing the URDF's range
