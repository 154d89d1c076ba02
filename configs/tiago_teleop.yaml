# Camera -> MediaPipe Pose -> retarget through the latent space -> TIAGo-SEA, both arms.
#
#   xcontrol up --config configs/tiago_teleop.yaml --mock        (the mock TIAGo)
#   xcontrol check --config configs/tiago_teleop.yaml --connect  (reach the robot, command nothing)
#   xcontrol up --config configs/tiago_teleop.yaml               (the robot, through its bridge)
#
# Stand 2-3 m in front of the camera, upper body in view. mirror: true makes the operator's
# right arm drive the robot's right arm when facing it (a selfie-flipped image).
name: tiago_teleop

bus:
  listen: [tcp/127.0.0.1:7450]
  # To reach the robot's bridge directly from this PC instead, add its endpoint:
  # connect: [tcp/10.68.0.1:7447]

robots:
  tiago_dual:
    driver:
      type: tiago_ros2
      connect: [tcp/10.68.0.1:7447]
      transport: bridge
      arms: [left, right]
      robot_cmd_timeout_s: 1.0        # the JTC's cmd_timeout; above PAL's 0.6 s goal_time
    mock: {lag_s: 0.03, latency_ticks: 2}
    host:
      rate_hz: 250
      command_timeout_s: 0.1
      state_timeout_s: 0.1            # joint_states arrive at 50 Hz: five periods
    limits:
      velocity_scale: 0.5             # half speed for a first teleoperation session
    restart: {policy: never}

nodes:
  camera:
    type: capture
    source: camera
    name: operator                    # the source name the retarget node reads
    camera_index: 0
    mirror: true
    segments: [LA, RA]
    min_confidence: 0.5
    restart: {policy: on-failure, max_restarts: 3, backoff_s: 1.0}
  retarget:
    type: retarget
    human: operator
    targets: [tiago_dual]
    # ik_iterations: 8                # polish each frame with the IK baseline (latent+ik):
    #                                 # right-arm NDS 0.080 -> 0.028 on held-out clips, ~27 ms/frame
    restart: {policy: on-failure, max_restarts: 3, backoff_s: 0.5}
