# The paper's thruster-lag case (Healey et al., Fig. 6, tau = 1.0 s) as `auv-servo reproduce`
# builds it: every rate 100 Hz, fast Kalman filter, k = eta/phi = 1 1/s. reproduce has no
# propeller limit; here it is the nodes' largest (2000 rad/s) so that `auv-servo run` takes it.
# `auv-servo stability --scenario paper_tau` analyses its linearised loop.
scenario:
  name: paper_tau
  description: 10 ft step, -4 ft/s current, tau = 1.0 s, noise +-0.5 ft, fast KF, 100 Hz (paper Fig. 6)
  duration_s: 60.0
  seed: 1
  initial_position_m: 0.0
  setpoint_m: -2.0
  rates:
    plant_rate_hz: 100.0
    sonar_rate_hz: 100.0
    control_rate_hz: 100.0
    truth_rate_hz: 20.0
  plant:
    current: -1.2192             # -4 ft/s
    tau: 1.0
    max_propeller_speed: 2000.0
  sonar:
    target_position: 5.048
    noise_model: uniform
    noise_amplitude: 0.1524      # +-0.5 ft
  estimator:
    process_noise: 10.0          # fast filter (m^2/s^5)
    measurement_noise: 0.00774192  # (0.5 ft)^2 / 3 in m^2
    gate_threshold: .inf
  controller:
    lambda1: 1.0
    lambda2: 1.0
    eta: 0.3048                  # 1 ft/s^2
    phi: 0.3048                  # 1 ft/s
    current_hat: -0.9144         # -3 ft/s
    max_propeller_speed: 2000.0
