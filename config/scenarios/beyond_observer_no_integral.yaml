# Beyond the paper: the Fig. 3 current mismatch (current -4 ft/s, estimate -1 ft/s) without
# integral action (lambda2 = 0), the disturbance observer cancelling the mismatch. Sonar
# WITHOUT noise through the fast Kalman filter (the node graph has no perfect-state mode).
# Run: auv-servo run --scenario beyond_observer_no_integral
scenario:
  name: beyond_observer_no_integral
  description: Fig. 3 current mismatch, lambda2 = 0, disturbance observer on (noise-free sonar)
  duration_s: 120.0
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
    noise_model: none
    min_range: 0.1
    max_range: 50.0
  estimator:
    process_noise: 10.0          # fast filter (m^2/s^5)
    measurement_noise: 0.00774   # (0.5 ft)^2 / 3 in m^2
    gate_threshold: 10.83        # chi-square(1) 99.9 %
    reacquire_count: 10
  controller:
    lambda1: 1.0
    lambda2: 0.0                 # no integral action
    eta: 0.3048                  # 1 ft/s^2
    phi: 0.3048                  # 1 ft/s
    boundary_layer: sat
    z_limit: 1.5
    current_hat: -0.3048         # -1 ft/s (Fig. 3)
    max_propeller_speed: 400.0
    disturbance_observer: true     # cancel the observed mismatch
