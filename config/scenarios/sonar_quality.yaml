# Fault scenario: 10 % of sonar returns of low quality (+0.5 m std), reported in Range variance
# Run: auv-servo run --scenario sonar_quality   (see docs/sonar_quality.md)
scenario:
  name: sonar_quality
  description: 10 % of sonar returns of low quality (0.5 m extra noise, variance on the Range message); dropped above 0.1 m^2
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
    quality_model: range         # variance = noise variance + variance_per_m * range
    variance_per_m: 0.002        # m^2/m
    low_quality_probability: 0.1
    low_quality_noise: 0.5       # m, extra Gaussian noise of a low-quality return
  estimator:
    process_noise: 10.0          # fast filter (m^2/s^5)
    measurement_noise: 0.00774   # (0.5 ft)^2 / 3 in m^2
    gate_threshold: 10.83        # chi-square(1) 99.9 %
    reacquire_count: 10
    max_return_variance: 0.1     # m^2: low-quality returns (variance >= 0.25 m^2) dropped
    use_return_variance: true    # R = the return's variance
  controller:
    lambda1: 1.0
    lambda2: 1.0
    eta: 0.3048                  # 1 ft/s^2
    phi: 0.3048                  # 1 ft/s
    boundary_layer: sat
    z_limit: 1.5
    current_hat: -0.9144         # -3 ft/s
    max_propeller_speed: 400.0
