"""Retargeting: human or robot motion to any robot, through the latent space or by IK."""

#: Retargeting methods: the latent model, the per-frame IK baseline, IK seeded per frame by the
#: latent model (ours; see :mod:`xcontrol.retarget.ik`), and the latent model through temporal
#: consistency (what the retarget node publishes: :mod:`xcontrol.retarget.consistency`).
METHODS = ("latent", "ik", "latent+ik", "latent+consistency")

#: How a robot source enters the latent space: through its own embedding E_r and E_X (the
#: paper), or through its keypoints (FK in its body frame) and the human encoder E_h.
ROBOT_PATHS = ("embedding", "keypoints")
