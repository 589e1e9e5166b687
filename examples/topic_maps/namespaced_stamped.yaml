# Topic map of a rig that publishes stamped geometry messages under a namespace
# (docs/your_own_stage.md): positions as geometry_msgs/PointStamped on /rig1/stage/position,
# forces as geometry_msgs/Vector3Stamped on /rig1/stage/force, both references recorded,
# every message stamped at its sample instant. Sample 0 is given as a time on the rig's clock
# because the recorder ran before the experiment started (earlier messages are left out).
# The plan and the controller were published by the rig as JSON strings (rcrid's format).
sample_time: 0.001             # 1 kHz
index: {method: stamp, tolerance: 0.1, t0: 1781000012.5}
roles:
  y:  {topic: /rig1/stage/position, type: geometry_msgs/msg/PointStamped, field: "point.{x,y}"}
  u:  {topic: /rig1/stage/force, type: geometry_msgs/msg/Vector3Stamped, field: "vector.{x,y}"}
  r1: {topic: /rig1/excitation/force, type: geometry_msgs/msg/Vector3Stamped, field: "vector.{x,y}"}
  r2: {topic: /rig1/excitation/position, type: geometry_msgs/msg/PointStamped, field: "point.{x,y}"}
plan_topic: /rig1/experiment/plan
controller_topic: /rig1/controller/cexp
