"""auv_sonar_servo."""
