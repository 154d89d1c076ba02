# The shipped default latent space: tiago_dual, kinova_gen3, g1 and jvrc trained end to end
# (talos is added afterwards with `xcontrol add-robot`). Trains in <= 45 min on a 2-core CPU.
# Loss weights, margin, omega and learning rate are the paper's; fk_consistency, fk_omega,
# mask_absent, embed_layers and the lr decay are ours, each measured on the held-out clips
# (README, "Default models").
#
#   xcontrol train --config configs/train/default.yaml --out runs/latent_base.pt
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
  fk_consistency: 15.0   # FK-consistency (ours); 15 beat 5 on the held-out clips (README)
  fk_omega: 3.0          # its EE weight (ours): lower NDS for some limb angle (README)
model:
  coupled: false
  mask_absent: true   # a robot's decoder reads zeros in the subspaces of segments it lacks (ours)
  embed_layers: 2     # E_r / D_r with one hidden layer of 256 (ours; see model/latent.py)
human_data:
  synthetic: true
eval:
  every: 500
  poses: 1024
