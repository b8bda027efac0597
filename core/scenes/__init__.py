"""Seeded simulated scenes: the single station of paper 000 (:mod:`core.scenes.seed000`) and
the networks of paper 001 (:mod:`core.scenes.seed001`).
"""
