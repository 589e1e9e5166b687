# Topic map of a ros2_control-style stage (docs/your_own_stage.md, "Topic map"):
# joint_state_broadcaster publishes sensor_msgs/JointState on /joint_states (the stage's two
# joints plus others, each message stamped by the controller manager at its sample instant),
# an effort controller takes std_msgs/Float64MultiArray commands on
# /effort_controller/commands (no header: the bag's receive time gives the sample), and the
# excitation's force reference r1 is published the same way on /rig/r1. r2 is not recorded:
# rcrid takes it from the plan (--plan FILE). Use:
#   rcrid analyze BAG --topic-map ros2_control_stage.yaml --plan plan.yaml --controller cexp.json
sample_time: 0.0004            # Ts [s]; must equal the plan's and the controller's
index:                         # default for every role: the header stamp
  method: stamp
  tolerance: 0.25              # |(stamp - t0)/Ts - k| <= 0.25 (100 us at 2.5 kHz)
  t0: first                    # sample 0 = the first message (or a time in s)
roles:
  y:                           # measured positions [m]
    topic: /joint_states
    type: sensor_msgs/msg/JointState
    field: position
    select: [stage_x, stage_y] # joint names, in the plan's axis order
  u:                           # plant input: the force the controller commands [N]
    topic: /effort_controller/commands
    type: std_msgs/msg/Float64MultiArray
    field: data
    index: {method: log_time}  # headerless: receive time, nearest sample
  r1:                          # force reference of the excitation [N]; optional
    topic: /rig/r1
    type: std_msgs/msg/Float64MultiArray
    field: data
    index: {method: log_time}
