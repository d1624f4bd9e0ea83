"""Perception: a CNN from camera frames to the sonar rays, its dataset and its training."""
