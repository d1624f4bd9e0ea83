"""Perception: camera frames to sonar rays, by a ray CNN (sonarnet) or a segmenter (segmentation) read by the Oracle."""
