# Adding a robot to a trained latent space: only the new robot's E_r / D_r are trained; the core
# (E_h, E_X, D_X) and the other robots stay bit-identical.
#
#   xcontrol add-robot --checkpoint runs/latent_base.pt --robot talos \
#       --config configs/train/add_robot.yaml --out xcontrol/assets/latent_default.pt
steps: 3500
seed: 1
lr: 1.0e-3         # constant: measured better for talos than a cosine decay to 1e-4
threads: 2
batch:
  human: 512
  robot: 512
  triplets: 2048
  temporal: 256
loss:
  margin: 0.05
  omega: 1.0
  contrastive: 10.0
  reconstruction: 5.0
  temporal: 0.1
  fk_consistency: 15.0
  fk_omega: 3.0
human_data:
  synthetic: true
eval:
  every: 500
  poses: 1024
