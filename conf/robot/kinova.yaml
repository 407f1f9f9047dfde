# Kinova Jaco 2 (j2s6s200), 6 joints; joints 1, 4 and 6 are continuous. Its SRDF gives the
# reference pose (arm_up) and disables no collision pair: the pairs are computed
# (pipeline/kinematics/srdf.py), cached by the URDF's digest, and
# written beside the babbled shards (data/babble/robot.srdf).
name: kinova
urdf: kinova_description/robots/kinova.urdf
srdf: kinova_description/srdf/kinova.srdf
ee_frame: j2s6s200_end_effector
locked_joints: {}        # the fingers are fixed joints in this URDF
latent_dim: 1            # no redundancy: a latent of size 1 carries the discrete branches
package_dirs: []
continuous_range: null   # [-pi, pi] for joints 1, 4 and 6
joint_limits: {}
