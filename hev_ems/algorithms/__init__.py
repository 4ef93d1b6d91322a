"""Strategies on the model: TB-LP; the MILP and relaxed LP as references; DP and ECMS."""
