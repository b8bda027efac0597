"""Geometry every stage shares: rotations on SO(3) and the closed-form similarity fit."""
