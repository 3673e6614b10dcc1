"""Closed-loop evaluation: one episode (simulation), its realised cost (realized_cost), Monte-Carlo
comparisons of policies on common random numbers (monte_carlo) and the Pareto sweep (pareto)."""
