"""Strategies on the model: TB-LP, and the MILP and relaxed LP as references."""
