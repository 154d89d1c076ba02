# Robot-to-robot mirroring (the paper's hardware experiment): the Kinova Gen3's measured joint
# state -> retarget -> the TIAGo's right arm, with the Kinova base aligned to TIAGo's right
# shoulder. The Kinova is moved by hand: its driver runs in passive mode (Kortex admittance, state
# only, it never sends a command).
#
#   xcontrol up --config configs/kinova_to_tiago.yaml            (the two robots)
#   xcontrol up --config configs/kinova_to_tiago.yaml --mock
#
# With --mock nothing moves the mock Kinova; publish targets to it to see the TIAGo follow
# (sim_tests/test_mirroring.py does), e.g. through a policy or `xcontrol goal` in another config.
name: kinova_to_tiago

bus:
  listen: [tcp/127.0.0.1:7450]

alignment:
  frames:
    # p_tiago_shoulder = R(rpy) p_kinova_base: the Gen3's base +z (up, the "candle") maps to the
    # TIAGo shoulder's forward (+x), base +y to left (+y), base +x to down (-z): the same
    # correspondence as the kinova_gen3 profile's body frame (rpy [0, -pi/2, 0] the other way).
    # Replace with `xcontrol calibrate` output (alignment.files) for a measured set-up.
    - {from: kinova_gen3/base, to: tiago_dual/shoulder_RA, rpy: [0.0, 1.5707963267948966, 0.0]}

robots:
  kinova_gen3:
    driver: {type: kinova_gen3, ip: 192.168.1.10, servoing: passive}
    mock: {lag_s: 0.02}
    host: {rate_hz: 250}
  tiago_dual:
    driver: {type: tiago_ros2, connect: [tcp/10.68.0.1:7447], arms: [right]}
    mock: {lag_s: 0.03, latency_ticks: 2}
    host: {rate_hz: 250, state_timeout_s: 0.1}
    limits: {velocity_scale: 0.5}

remote:
  targets: [kinova_gen3]              # the Kinova's targets (if any) come from outside

nodes:
  mirror:
    type: retarget
    robot: kinova_gen3
    targets: [tiago_dual]
    segments: {tiago_dual: [RA]}      # the left arm stays at home
    max_rate_hz: 50.0
