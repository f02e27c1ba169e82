"""Muscle-driven analysis of the closed-loop limb: muscle sets, path geometry, static optimization, contact forces.

docs/muscles.md explains the model, the default muscle set's source and registration, and the outputs.
"""
