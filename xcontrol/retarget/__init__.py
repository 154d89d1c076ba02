"""Retargeting: human or robot motion to any robot, through the latent space or by IK."""
