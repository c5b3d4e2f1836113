"""Perturbation compensators: time-delay estimation (5.16), HPC (3.13)-(3.16), TLUC (4.8)-(4.12)."""
