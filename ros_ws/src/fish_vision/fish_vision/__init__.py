"""fishrig's vision library (no rclpy): background model, colour classifier and its LUT, the tracker
pipeline, frame sources, the display's renderer and sprite, ArUco markers and the simulated camera view."""
