# config/paper_tracking.yaml with the default gains of the releases before the tuned ones
# (gains.k1 25, gains.k2 10, observer.q_f 1.0): the starting point from which ipid_tune found
# this release's defaults. `python bench/bench_tune.py --scenario bench/data/paper_tracking_previous_gains.yaml`
# Section IV of the paper, tracking: x_r = sin 2t, y_r = sin t/2, 30 dB white Gaussian noise,
# Ts = 0.01 s, robot at rest at the origin with heading 0. The same file feeds
#   ipid_offline config/paper_tracking.yaml
#   sim_unicycle --ros-args --params-file config/paper_tracking.yaml
#   ipid_controller --ros-args --params-file config/paper_tracking.yaml
# The controller section holds the project's default settings; the paper's literal recipe is
# `ipid_offline config/paper_tracking.yaml --controller paper`.
sim_unicycle:
  ros__parameters:
    rate_hz: 100.0
    initial_pose: [0.0, 0.0, 0.0]
    noise:
      snr_db: 30.0
      # mean square of the reference over the 20 s run, as awgn(x, 30, 'measured') measures
      # it (checked by test_scenario_noise_power_is_the_reference_mean_square in
      # test/test_controller.py): std 0.0225 m in x, 0.0218 m in y
      signal_power: [0.50609673, 0.47701204]
      seed: 1
ipid_controller:
  ros__parameters:
    rate_hz: 100.0
    gains: {k1: 25.0, k2: 10.0}
    observer: {q_f: 1.0}
    reference:
      type: sinusoid
      x: {offset: 0.0, amplitude: 1.0, frequency: 2.0, phase: 0.0}
      y: {offset: 0.0, amplitude: 1.0, frequency: 0.5, phase: 0.0}
ipid_offline:
  ros__parameters:
    duration_s: 20.0
    steady_from_s: 10.0
