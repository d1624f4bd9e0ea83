"""The Oracle: drivability scores from a segmentation, projected onto the ground, and the rays cast on them."""
