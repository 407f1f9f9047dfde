# The place-base demo's workbench, in the world frame (m; quaternions x y z w): a solid
# bench whose top is at z = 0.4 m (its near edge at x = 0.75 m), a shelf board over its
# right half (y > 0) with its top at z = 0.55 m on two posts at the back, and a wall behind.
# The demo's tasks (pipeline/placement.py demo_tasks) are grasps of two cans standing on the
# bench's left half and top-down placements onto the shelf: the cans are the targets, not
# obstacles. The robot may stand anywhere around the bench: bases whose base link or arm
# touches the scene are excluded (pipeline place-base, place.demo_scene).
frame: world
objects:
  - name: bench
    box: {size: [0.6, 1.4, 0.4]}
    pose: {position: [1.05, 0.0, 0.2], quaternion_xyzw: [0, 0, 0, 1]}
  - name: shelf
    box: {size: [0.4, 0.54, 0.02]}
    pose: {position: [1.0, 0.35, 0.54], quaternion_xyzw: [0, 0, 0, 1]}
  - name: post_left
    cylinder: {radius: 0.015, length: 0.13}     # axis along the object's z
    pose: {position: [1.17, 0.1, 0.465], quaternion_xyzw: [0, 0, 0, 1]}
  - name: post_right
    cylinder: {radius: 0.015, length: 0.13}
    pose: {position: [1.17, 0.6, 0.465], quaternion_xyzw: [0, 0, 0, 1]}
  - name: wall
    box: {size: [0.05, 2.4, 1.5]}
    pose: {position: [1.45, 0.0, 0.75], quaternion_xyzw: [0, 0, 0, 1]}
