"""Layer 1: keypoints, body frames, segment features and metrics (pure torch/numpy, no I/O)."""
