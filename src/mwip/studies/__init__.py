"""Studies: the reproduction, driving, Monte Carlo and tuning, and the controller catalogue."""
