"""Approximate dynamic programming: the SMDP Bellman operator (bellman) and its quadrature, value
approximators, value iteration, the belief-space tuning, and the grid optimum every claim about
the method is checked against (reference_optimum)."""
