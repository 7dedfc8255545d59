"""Headless drawing: frames with imagined ghosts, videos, terrain figures, run plots."""
