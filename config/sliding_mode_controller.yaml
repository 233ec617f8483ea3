# ros2 run auv_sonar_servo sliding_mode_controller --ros-args --params-file config/sliding_mode_controller.yaml
/**/sliding_mode_controller:                  # any namespace: -r __ns:=/auv1 keeps these values
  ros__parameters:
    use_sim_time: true
    lambda1: 1.0
    lambda2: 1.0
    eta: 0.3048                # 1 ft/s^2
    phi: 0.3048                # 1 ft/s
    boundary_layer: sat
    z_limit: 1.5
    current_hat: -0.9144       # -3 ft/s
    max_propeller_speed: 400.0
    setpoint: -2.0             # 2 m in front of the target
    min_standoff: 1.0          # setpoints must lie in [-max_standoff, -min_standoff] m
    max_standoff: 45.0
    setpoint_rate_limit: 0.0   # m/s; 0 = setpoints as steps (the paper)
    control_rate_hz: 20.0
    estimate_timeout_s: 0.25
