"""Figures (never imported by the library's core)."""
