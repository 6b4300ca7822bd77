"""fishrig rig console: watch, set up and steer a run live in a browser."""
