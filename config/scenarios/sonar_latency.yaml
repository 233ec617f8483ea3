# Sonar latency (issue: a single-beam altimeter's 0.8 s delay oscillated a small ROV until it
# was compensated): the paper's 10 ft step with every sonar return delivered 0.8 s plus a
# uniform 0-0.1 s jitter after it was taken, stamped at acquisition. The estimator fuses each
# return at its stamp and the controller carries the estimate to now through the commands it
# sent since (latency_horizon_s); a medium filter (q = 3) keeps the velocity noise the
# prediction multiplies by the delay small. --set controller.latency_horizon_s=0 turns the
# compensation off (then the estimate is too old for estimate_timeout_s: raise it to 1.5 s to
# see the oscillation). docs/sonar_latency.md holds the evidence and the latency x k map.
scenario:
  name: sonar_latency
  description: 10 ft step with the sonar's returns 0.8 s late (+0-0.1 s jitter), compensated by the controller's latency predictor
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
    latency: 0.8                 # s, acquisition to publish
    latency_jitter: 0.1          # s, uniform extra delay per return, delivered in order
  estimator:
    process_noise: 3.0           # medium filter (m^2/s^5)
    measurement_noise: 0.00774   # (0.5 ft)^2 / 3 in m^2
    gate_threshold: 10.83        # chi-square(1) 99.9 %
    reacquire_count: 10
  controller:
    lambda1: 1.0
    lambda2: 1.0
    eta: 0.1524                  # 0.5 ft/s^2: k = eta/phi = 0.5 /s (the latency x k map: docs/sonar_latency.md)
    phi: 0.3048                  # 1 ft/s
    boundary_layer: sat
    z_limit: 1.5
    current_hat: -0.9144         # -3 ft/s
    max_propeller_speed: 400.0
    latency_horizon_s: 1.0       # s: the predictor bridges estimates up to 0.25 + 1.0 s old
