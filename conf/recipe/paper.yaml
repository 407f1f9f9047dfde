# @package train
# The paper's recipe (section IV-A-b): plain MLPs F 6x500, I 9x500, B-NAF 4 layers x 66,
# Adam 1e-4 (F, I) / 5e-3 (D), losses L_q, L_c, L_z (+ forward fit), no exact-FK losses.
recipe: paper
lr_fi: 1.0e-4
lr_d: 5.0e-3
lr_schedule: constant
nets:
  f_width: 500
  f_layers: 6
  i_width: 500
  i_layers: 9
  residual: false
  bounded: false
  d_hidden_factor: 6
  d_layers: 4
  d_flows: 1
  wrist_feature: false
loss:
  q: 1.0
  c: 1.0
  z: 1.0
  fwd: 1.0
  fk: 0.0
  fk_random: 0.0
  rot_weight: 0.1
  mmd_samples: 256     # rows of the batch used for the MMD
feasibility:
  enabled: false        # feasible() = the paper's rule: log p(x) >= rho_x
flow:
  enabled: false        # the paper: candidates from I(x, z)
