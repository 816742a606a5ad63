"""Photoelastic force solvers (``photoelastic``, ``gsquared``) and their tools."""
