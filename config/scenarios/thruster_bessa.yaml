# Thruster models (docs/thruster_models.md): the paper_step setting with a Bessa thruster
# (propeller speed state with viscous and quadratic motor damping, half each at the trim
# propeller speed, time constant tau = 1.0 s there), under the fixed lag compensation that
# assumes a first-order lag of 1.0 s.
# Run: auv-servo run --scenario thruster_bessa
scenario:
  name: thruster_bessa
  description: Bessa thruster (tau = 1.0 s at trim) under first-order lag compensation (tau_hat = 1.0 s)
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
    tau: 1.0
    max_propeller_speed: 400.0   # rad/s (3820 rpm)
    thruster_model: bessa        # propeller speed state; time constant tau at the trim speed
    bessa_viscous_fraction: 0.5  # viscous share of the motor damping at the trim speed
  sonar:
    target_position: 5.048       # odom; the vehicle starts 5.048 m from the target
    noise_model: uniform
    noise_amplitude: 0.1524      # +-0.5 ft
    min_range: 0.1
    max_range: 50.0
  estimator:
    process_noise: 10.0          # fast filter (m^2/s^5)
    measurement_noise: 0.00774   # (0.5 ft)^2 / 3 in m^2
    gate_threshold: 10.83        # chi-square(1) 99.9 %
    reacquire_count: 10
  controller:
    lambda1: 1.0
    lambda2: 1.0
    eta: 0.3048                  # 1 ft/s^2
    phi: 0.3048                  # 1 ft/s
    boundary_layer: sat
    z_limit: 1.5
    current_hat: -0.9144         # -3 ft/s
    max_propeller_speed: 400.0
    thruster_tau_hat: 1.0          # s: lag compensation on, its predictor a first-order lag
    thrust_rolloff: 0.2            # s
