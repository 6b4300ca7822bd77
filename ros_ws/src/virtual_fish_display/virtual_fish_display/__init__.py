"""Virtual fish display: agent action -> virtual-fish motion (first-order lag), rendered to a window
or /display/image."""
