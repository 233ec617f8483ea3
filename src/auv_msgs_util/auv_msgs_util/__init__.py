"""auv_msgs_util."""
