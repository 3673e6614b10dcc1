"""State estimation from noisy, intermittent measurements: the particle filter."""
