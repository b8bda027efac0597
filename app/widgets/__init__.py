"""Reusable widgets: plots, tables, status indicators, the step navigator."""
