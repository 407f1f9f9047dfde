# A workbench in front of the Panda, in its base frame (m; quaternions x y z w).
# The table's top is the plane z = 0 (the base link stands just behind its edge), a shelf
# board on two posts over its left half, a wall behind it and a ball on it.
# Used by benchmarks/scene.py and `pipeline evaluate --scene`.
frame: base
objects:
  - name: table
    box: {size: [0.8, 1.2, 0.04]}
    pose: {position: [0.65, 0.0, -0.02], quaternion_xyzw: [0, 0, 0, 1]}
  - name: shelf
    box: {size: [0.4, 0.6, 0.02]}
    pose: {position: [0.65, 0.35, 0.45], quaternion_xyzw: [0, 0, 0, 1]}
  - name: post_left
    cylinder: {radius: 0.015, length: 0.44}    # axis along the object's z
    pose: {position: [0.83, 0.08, 0.22], quaternion_xyzw: [0, 0, 0, 1]}
  - name: post_right
    cylinder: {radius: 0.015, length: 0.44}
    pose: {position: [0.83, 0.62, 0.22], quaternion_xyzw: [0, 0, 0, 1]}
  - name: wall
    box: {size: [0.04, 1.2, 1.0]}
    pose: {position: [1.07, 0.0, 0.5], quaternion_xyzw: [0, 0, 0, 1]}
  - name: ball
    sphere: {radius: 0.06}
    pose: {position: [0.45, -0.3, 0.06], quaternion_xyzw: [0, 0, 0, 1]}
