"""The pybullet world, the car and its sensors."""

from racing.sim import client as _client  # noqa: F401  (imports pybullet before anyone else, quietly)
