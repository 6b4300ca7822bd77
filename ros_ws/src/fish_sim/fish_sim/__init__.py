"""Simulated school (paper section 4.1): publishes /school/centroid (and /clock) in place of camera
and tracker."""
