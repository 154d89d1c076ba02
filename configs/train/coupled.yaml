# Ablation: the coupled (one 80-D whole-body space) variant of default.yaml.
# (talos is added afterwards with `xcontrol add-robot`). Sized to train in <= 45 min on a 2-core
# CPU. Loss weights, margin, omega and learning rate are the paper's; fk_consistency is ours
# (see README, "Default checkpoint").
#
#   xcontrol train --config configs/train/default.yaml --out runs/latent_coupled.pt
robots: [tiago_dual, kinova_gen3, g1, jvrc]
steps: 9000
seed: 0
lr: 1.0e-3
threads: 2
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
  fk_consistency: 5.0
model:
  coupled: true
human_data:
  synthetic: true
eval:
  every: 500
  poses: 1024
