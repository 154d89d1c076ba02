# Pick and place with the Kinova Gen3 and its Robotiq 2F-85 through the latent policy (paper
# Section II-E): pre-grasp, grasp, close, lift, place, open, retreat (goals/pick_place_kinova.yaml).
#
#   xcontrol up --config configs/kinova_pick_place.yaml --mock
#   xcontrol goal kinova_gen3 0.45 0.0 0.40 --frame base --horizon 2.0   (more goals afterwards)
name: kinova_pick_place

bus:
  listen: [tcp/127.0.0.1:7450]

robots:
  kinova_gen3:
    driver: {type: kinova_gen3, ip: 192.168.1.10, gripper: true}
    mock: {lag_s: 0.02, gripper: true}
    host: {rate_hz: 250, command_timeout_s: 0.1}

nodes:
  pick_place:
    type: policy
    robot: kinova_gen3
    sequence: goals/pick_place_kinova.yaml
    tolerance_m: 0.02                 # each goal within 2 cm of the measured end effector
    settle_s: 1.0
    refine: true                      # the final latent refinement (beyond the paper): with the
                                      # shipped models the policy alone ends ~3 cm from the first
                                      # goal; the refinement brings each reach within 1 cm
    # checkpoint / policy: omitted -> xcontrol/assets/latent_default.pt, policy_default.pt
