"""Closed-loop simulation engines (numpy batch loop, compiled loop) and their one result type."""
