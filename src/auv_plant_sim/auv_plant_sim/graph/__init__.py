"""The node graph in one process: set-up, run, fleets, and ``auv-servo run``."""
