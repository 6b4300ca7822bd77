"""fish_foxglove: the live graph over the Foxglove WebSocket protocol (foxglove-sdk)."""
