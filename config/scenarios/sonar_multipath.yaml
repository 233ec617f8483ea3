# Fault scenario: the sonar locks on to a second bounce (twice the range) three times
# Run: auv-servo run --scenario sonar_multipath   (see docs/sonar_quality.md)
scenario:
  name: sonar_multipath
  description: the sonar returns a second bounce at twice the range for 1.5 s, 3 s and 3 s
  duration_s: 60.0
  seed: 1
  initial_position_m: 0.0        # odom
  setpoint_m: -2.0               # target frame: 2 m stand-off in front of the target
  rates:
    plant_rate_hz: 100.0
    sonar_rate_hz: 20.0
    control_rate_hz: 20.0
    truth_rate_hz: 20.0          # /truth/odom and /thruster/thrust
  plant:
    current: -1.2192             # -4 ft/s
    tau: 0.0
    max_propeller_speed: 400.0   # rad/s (3820 rpm)
  sonar:
    target_position: 5.048       # odom; the vehicle starts 5.048 m from the target
    noise_model: uniform
    noise_amplitude: 0.1524      # +-0.5 ft
    min_range: 0.1
    max_range: 50.0
    multipath_windows: [[1.0, 2.5], [20.0, 23.0], [40.0, 43.0]]   # approach, hover, hover
    multipath_mode: double       # 2 x the true range, with the usual noise
  estimator:
    process_noise: 10.0          # fast filter (m^2/s^5)
    measurement_noise: 0.00774   # (0.5 ft)^2 / 3 in m^2
    gate_threshold: 10.83        # chi-square(1) 99.9 %
    reacquire_count: 10
    multipath_check: true        # a re-acquire must agree with the motion reference
    multipath_rate_tolerance: 0.3   # m/s
    multipath_hold_s: 5.0        # a candidate refused this long is taken as real
  controller:
    lambda1: 1.0
    lambda2: 1.0
    eta: 0.3048                  # 1 ft/s^2
    phi: 0.3048                  # 1 ft/s
    boundary_layer: sat
    z_limit: 1.5
    current_hat: -0.9144         # -3 ft/s
    max_propeller_speed: 400.0
