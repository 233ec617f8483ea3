# ros2 run auv_plant_sim plant_sim --ros-args --params-file config/plant_sim.yaml
# The paper's vehicle (SI units) under a -4 ft/s current with +-0.5 ft uniform sonar noise.
/**/plant_sim:                  # any namespace: -r __ns:=/auv1 keeps these values
  ros__parameters:
    plant_rate_hz: 100.0
    sonar_rate_hz: 20.0
    truth_rate_hz: 20.0
    publish_clock: true        # own sim time and publish /clock (others: use_sim_time:=true)
    sim_speed: 1.0             # simulated seconds per wall second
    initial_position: 0.0
    seed: 1
    current: -1.2192
    tau: 0.0
    max_propeller_speed: 400.0
    thruster_model: first_order  # or zero_order (tau 0), yoerger, bessa (tau > 0)
    deadband: 0.0              # rad/s
    reverse_thrust_ratio: 1.0
    thrust_rate_limit: 0.0     # m/s^3 (thrust per unit mass), 0 = none
    diagnostics_rate_hz: 1.0   # /diagnostics: thruster model, deadband and rate-limit steps
    target_position: 5.048
    noise_model: uniform
    noise_amplitude: 0.1524
    min_range: 0.1
    max_range: 50.0
