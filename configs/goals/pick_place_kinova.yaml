# Pick and place with the table-mounted Kinova Gen3 and a Robotiq 2F-85, through the latent
# policy (paper Section II-E). Positions are the tool flange in the robot's base frame
# (base_link: x out over the table, y left, z up) [m]. The flange stays >= 0.20 m above the
# table (the profile's workspace box: the 2F-85 fingertips are ~0.15 m beyond the flange), so
# "grasp" at z = 0.22 puts the fingertips ~0.07 m above the table, around a small object.
#
#   xcontrol goals check configs/goals/pick_place_kinova.yaml --robot kinova_gen3
#   xcontrol goals run configs/goals/pick_place_kinova.yaml --robot kinova_gen3 --out pp.npz
#
# The runtime sends the same sequence over the bus to a driver (GoalSequence.to_dict()).
name: pick and place (kinova_gen3)
robot: kinova_gen3
on_failure: stop
steps:
  - {reach: [0.50, -0.10, 0.40], frame: base, horizon: 2.5, arm: right, hold: 0.2}  # pre-grasp above the object
  - {reach: [0.50, -0.10, 0.22], frame: base, horizon: 1.5, arm: right, hold: 0.2}  # grasp: down onto it
  - {gripper: close, arm: right, hold: 0.8}                                        # close the 2F-85
  - {reach: [0.50, -0.10, 0.45], frame: base, horizon: 1.5, arm: right, hold: 0.2}  # lift
  - {reach: [0.35, 0.35, 0.40], frame: base, horizon: 2.5, arm: right}              # carry above the place spot
  - {reach: [0.35, 0.35, 0.23], frame: base, horizon: 1.5, arm: right, hold: 0.2}   # place: down
  - {gripper: open, arm: right, hold: 0.8}                                         # release
  - {reach: [0.35, 0.35, 0.45], frame: base, horizon: 1.5, arm: right}              # retreat upwards
