"""The physical model, written once: array backends, the dynamics, the aerodynamics and the MLP."""
