# The grasp demo's tables, in the Panda's base frame (m): the two cans stand on them at
# (+-0.8, 0, 0) (grasp.object_positions), each table's top the plane z = 0. A grasp whose
# hand or arm would pass through a table is rejected, with its reason (pipeline grasp-demo,
# grasp.scene).
frame: base
objects:
  - name: table_front
    box: {size: [0.6, 0.8, 0.3]}
    pose: {position: [0.8, 0.0, -0.15], quaternion_xyzw: [0, 0, 0, 1]}
  - name: table_back
    box: {size: [0.6, 0.8, 0.3]}
    pose: {position: [-0.8, 0.0, -0.15], quaternion_xyzw: [0, 0, 0, 1]}
