# Fine-tuning TIAGo++'s embedding in the default latent space: training starts from the E_r / D_r
# that `xcontrol train` gave it, and only those change (the core and the other robots stay
# bit-identical). The base config's fk_omega 3 is one trade of limb direction for hand position
# for every robot; this run moves TIAGo++ alone towards limb direction (fk_omega 1.5), from
# 3e-4 (the base went from 1e-3 to 1e-4) down to 3e-5 (ours; README, "Default models").
#
#   xcontrol add-robot --checkpoint runs/latent_talos.pt --robot tiago_dual --fine-tune \
#       --config configs/train/fine_tune_tiago.yaml --out xcontrol/assets/latent_default.pt
steps: 1000
seed: 1
lr: 3.0e-4
lr_final: 3.0e-5   # cosine decay to this at the last step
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
  fk_omega: 1.5
human_data:
  synthetic: true
eval:
  every: 250
  poses: 1024
