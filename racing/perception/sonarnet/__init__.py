"""SonarNet: the ray CNN from 3 stacked frames straight to the sonar rays, its training and plug-and-play wrapper."""
