# ros2 run auv_sonar_servo range_estimator --ros-args --params-file config/range_estimator.yaml
/**/range_estimator:                  # any namespace: -r __ns:=/auv1 keeps these values
  ros__parameters:
    use_sim_time: true
    process_noise: 10.0        # fast filter, m^2/s^5
    measurement_noise: 0.00774 # (0.5 ft)^2/3 in m^2
    gate_threshold: 10.83      # chi-square(1) 99.9 %
    reacquire_count: 10
    stale_timeout_s: 0.5
    coast_timeout_s: 0.2
    confirm_count: 10          # returns that confirm a (re-)initialised filter before publishing
    predict_to_arrival: false  # true: a late return's estimate predicted to its arrival (command-blind)
    # signal quality and multipath (docs/sonar_quality.md), off by default:
    # max_return_variance: 0.1       # m^2: returns whose Range variance is above are dropped
    # use_return_variance: true      # R = each return's Range variance
    # multipath_check: true          # a re-acquire must agree with the motion reference
    # multipath_rate_tolerance: 0.3  # m/s
    # multipath_hold_s: 5.0          # s: a refused candidate persisting this long is real
