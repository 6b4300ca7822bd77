"""Real-fish tracker: camera image -> real-school centroid in viewport coordinates (paper section 5.1)."""
