"""Docking the transmitter to the site: control points, the Helmert transform and its PROJ
strings, and the weighted estimate with its outlier tests.
"""
