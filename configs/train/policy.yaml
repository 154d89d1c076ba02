# The shipped goal-reaching policy (c-VAE, paper Sections II-E and IV-A), trained on human motion
# only in the latent space of a latent checkpoint. One network serves both arms (arm code in the
# condition, see xcontrol/training/policy.py). Sized to train in <= 10 min on a 2-core CPU.
#
#   xcontrol train-policy --checkpoint xcontrol/assets/latent_default.pt \
#       --out xcontrol/assets/policy_default.pt --config configs/train/policy.yaml
#
# Not a latent-space config (xcontrol train): load it with load_policy_config.
arms: [LA, RA]
fps: 50.0              # [Hz] data frame rate = control rate of the runner
steps: 4000
batch: 1024            # triplets (t, t+1, t_G) per step
lr: 1.0e-3             # Adam, constant (paper)
kl_weight: 1.0e-4      # lambda_KL (paper)
normalized_recon: false
seed: 0
threads: 1             # one thread: two oversubscribe a shared 2-core CPU (much slower)
model:
  hidden: 256          # paper: 8 linear layers of 256 units, ELU, 32-D latent
  layers: 8
  latent_dim: 32
data:
  synthetic_sequences: 6000
  duration_s: [1.0, 3.0]
  hold_fraction: [0.1, 0.4]
  straight_paths: true
  chunk: 250
  humanml3d: []
  bvh: []
  mirror: true
  synthetic_fraction: 0.5
  max_goal_s: 3.0
eval:
  every: 500
  sequences: 200
