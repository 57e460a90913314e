"""Reproductions of the spec's experiments."""
