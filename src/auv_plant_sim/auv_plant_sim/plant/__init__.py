"""The simulated vehicle: surge dynamics with thruster lag and current, the sonar model, the plant
node."""
