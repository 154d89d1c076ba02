"""Retargeting: human or robot motion to any robot, through the latent space or by IK."""

#: Retargeting methods: the latent model, the per-frame IK baseline, and IK seeded per frame
#: by the latent model (ours; see :mod:`xcontrol.retarget.ik`).
METHODS = ("latent", "ik", "latent+ik")
