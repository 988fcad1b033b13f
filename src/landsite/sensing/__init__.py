"""Sensing: the camera convention, frames, and the step from an image to per-cell trials."""
