"""quadstation's simulated vehicle: the truth plant, its perturbations, and the simulate call."""
