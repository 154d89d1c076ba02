# Ablation (paper, Table I): the coupled variant of default.yaml, one 80-D whole-body space.
# Everything else as in default.yaml (mask_absent has no effect in the coupled model).
#
#   xcontrol train --config configs/train/coupled.yaml --out runs/latent_coupled.pt
robots: [tiago_dual, kinova_gen3, g1, jvrc]
steps: 7000
seed: 0
lr: 1.0e-3
lr_final: 1.0e-4   # cosine decay to this at the last step (ours; the paper keeps 1e-3)
threads: 2      # both cores: 7000 steps took 37 min alone on this 2-core CPU
checkpoint_every: 500
batch:
  human: 512        # human poses per step (synthetic generator)
  robot: 512        # robot poses per robot per step, sampled uniformly and passed through FK
  triplets: 2048    # random triplets per subspace per step
  temporal: 256     # human pose pairs decoded to every robot (temporal + FK-consistency losses)
loss:
  margin: 0.05
  omega: 1.0
  contrastive: 10.0
  reconstruction: 5.0
  latent_consistency: 1.0
  temporal: 0.1
  fk_consistency: 15.0
  fk_omega: 3.0
model:
  coupled: true
  mask_absent: true   # a robot's decoder reads zeros in the subspaces of segments it lacks (ours)
  embed_layers: 2     # E_r / D_r with one hidden layer of 256 (ours; see model/latent.py)
human_data:
  synthetic: true
eval:
  every: 500
  poses: 1024
