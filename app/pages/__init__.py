"""The pages of the guided workflow, one per step."""
