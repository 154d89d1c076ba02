# The README's main job: a generated human motion replayed -> retargeted through the latent
# space -> a mock TIAGo++ (both arms) and a mock Kinova Gen3 (right arm), each behind its own
# driver host (validation, safety shield, Ruckig), all separate processes on a loopback Zenoh bus.
#
#   xcontrol up --config configs/demo.yaml --mock --duration 10      (make demo)
#   xcontrol status --config configs/demo.yaml                       (from another terminal)
#
# The drivers name the real backends; --mock swaps each for the mock driver (same host path).
name: demo

bus:
  listen: [tcp/127.0.0.1:7450]     # loopback only, multicast scouting off (the default)

robots:
  tiago_dual:
    driver:
      type: tiago_ros2
      connect: [tcp/10.68.0.1:7447]   # the robot's zenoh-bridge-ros2dds
    mock: {lag_s: 0.02, latency_ticks: 1}
    host:
      rate_hz: 250                    # shared 2-core machine: 250 Hz keeps every loop on time
      command_timeout_s: 0.1          # hold 0.1 s after the last valid target (MoveIt Servo)
      state_timeout_s: 0.1            # the real robot's joint_states arrive at 50 Hz
  kinova_gen3:
    driver:
      type: kinova_gen3
      ip: 192.168.1.10
    mock: {lag_s: 0.02, latency_ticks: 1}
    host:
      rate_hz: 250
      command_timeout_s: 0.1

nodes:
  operator:
    type: capture
    source: synthetic                 # the synthetic reaching generator, replayed in real time
    rate_hz: 30.0
    synthetic_reaches: 8
    loop: true
  retarget:
    type: retarget
    human: operator
    targets: [tiago_dual, kinova_gen3]
    # checkpoint: omitted -> the shipped xcontrol/assets/latent_default.pt
