# rcrid rig: parameters of the four node processes (ROS 2 params-file format).
# `rcrid experiment --params FILE` passes this file to every node; each node refuses
# unknown parameters and checks types and ranges (`ros2 param describe` shows them).
# The runner overrides plan_file, output_dir, bag_name and the stall timeouts, and
# plant_file / controller_file when given (`--plant-file`, `--controller`).
plant_node:
  ros__parameters:
    plant_file: ""              # empty: the built-in wafer stage; else a plant file (YAML)
    measurement_std: 2.0e-9     # white measurement noise on y [m]
    disturbance_std: 0.02       # white input force disturbance [N]
    seed: 0                     # noise seed
    min_subscribers: 1          # the controller on /stage/y
    stall_timeout: 10.0         # [s] max wait for u[k]
    start_timeout: 60.0         # [s] max wait for plan and subscribers
    wakeup_latency_us: 0        # CPU wake-up latency limit during the run (-1: none; README, "Speed")
controller_node:
  ros__parameters:
    controller_file: ""         # empty: Cexp (rcrid_nodes.controller.cexp()) for the plan
    nominal_mass: 20.0          # [kg] per axis: the rigid-body model the controller must
                                # stabilise and Cexp is designed on (0: no check)
    min_subscribers: 2          # recorder, excitation on /stage/block (the plant on /stage/u)
    stall_timeout: 10.0
excitation_node:
  ros__parameters:
    plan_file: ""               # empty: config/default_plan.yaml
    lead_blocks: 4              # blocks of r (0.1 s each) ahead of the controller's progress
    min_subscribers: 2          # controller, recorder on /excitation/block
    stall_timeout: 10.0
recorder_node:
  ros__parameters:
    output_dir: bags
    bag_name: ""                # empty: rcrid_<date>_<time>
    status_period: 0.5          # [s] /recorder/status and chunk flush period
    poll_period: 0.02           # [s] sleep between batches (DDS queues up to 5000 blocks per topic)
    compression: zstd           # zstd | lz4 | none
