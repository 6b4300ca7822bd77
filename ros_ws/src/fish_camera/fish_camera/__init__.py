"""Camera node: V4L2/UVC device, video file or image folder -> sensor_msgs/Image on /camera/image_raw."""
