"""Training and adaptation of the latent space and the latent policy (uses layers 1-3)."""
