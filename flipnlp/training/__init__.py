"""The surrogate's data and its training."""
