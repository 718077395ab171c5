"""Figures and animations: they consume results and never drive a computation."""
