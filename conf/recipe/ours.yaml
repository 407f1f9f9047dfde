# @package train
# Beyond the paper, for a CPU budget: residual nets with LayerNorm; I bounded to the joint
# limits and fed the wrist point (p + R c, from the chain's geometry); losses through the
# exact batched kinematics, for z from F and for random z (so every latent gives a valid
# solution); Adam 1e-3 with a cosine decay. D is the paper's B-NAF (4 layers x 66), stepped
# on 4x the rows of each batch (train.d_batch_factor), since it is cheap.
recipe: ours
lr_fi: 1.0e-3
lr_d: 5.0e-3
lr_schedule: cosine
nets:
  f_width: 256
  f_layers: 4
  i_width: 512
  i_layers: 6
  residual: true
  bounded: true
  d_hidden_factor: 6
  d_layers: 4
  d_flows: 1
  wrist_feature: true
loss:
  q: 1.0
  c: 0.5
  z: 1.0
  fwd: 1.0
  fk: 10.0
  fk_random: 10.0
  rot_weight: 0.2     # 50 mm of position error weighs like 10 deg of rotation
  mmd_samples: 256     # rows of the batch used for the MMD
feasibility:
  enabled: true         # feasible() = the classifier on IK-labelled poses
flow:
  enabled: true         # sample_inverse()/solve() draw from the flow p(q | x)
