"""Optimisation programs built from a problem, solved through ``trajopt.backends``."""
