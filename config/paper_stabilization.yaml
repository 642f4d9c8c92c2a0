# Section IV of the paper, stabilisation at the point (4, 1), 30 dB white Gaussian noise,
# Ts = 0.01 s, robot at rest at the origin with heading 0. See paper_tracking.yaml for use.
sim_unicycle:
  ros__parameters:
    rate_hz: 100.0
    initial_pose: [0.0, 0.0, 0.0]
    noise:
      snr_db: 30.0
      # mean square of the reference (4, 1) (awgn 'measured'): std 0.126 m in x, 0.0316 m in y
      signal_power: [16.0, 1.0]
      seed: 1
ipid_controller:
  ros__parameters:
    rate_hz: 100.0
    reference:
      type: point
      point: [4.0, 1.0]
ipid_offline:
  ros__parameters:
    duration_s: 20.0
    steady_from_s: 10.0
