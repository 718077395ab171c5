"""Studies: the reproduction, the driving study, Monte Carlo studies and tuning."""
