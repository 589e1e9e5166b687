"""Rig plus live identification, the common case, in one launch (full ROS 2 install).

    ros2 launch rcrid_nodes experiment.launch.py plan_file:=/path/plan.yaml
    ros2 launch rcrid_nodes experiment.launch.py live_view:=true

The identification node starts with the rig's four nodes and listens live. Nothing is
counted by hand: the rig's publishers wait until every subscription the ROS graph shows
on their topics is matched (``rawio.RigPeers``), and this launch also declares the
identification node as one more subscriber of the block topics (``min_subscribers`` + 1
on controller and excitation, the publishers of ``/stage/block`` and ``/excitation/block``),
so its samples are never lost, however the nodes' start-up interleaves.

How it ends: when plant, controller and excitation have exited 0 (plan complete), the
recorder gets SIGINT and finalises the bag; the launch ends when the identification node
has published and written its results (``exit_when_done``). Its exit status is the
launch's: 0 only for a complete result; a node exiting non-zero ends the launch with
status 1 and names it.

Arguments: ``plan_file``, ``params_file``, ``output_dir``, ``bag_name`` (default
``rcrid_<date>_<time>``), ``results_dir`` (default ``results/<bag_name>``), ``config``,
``live_view``, ``live_view_port``, ``plant_file`` and ``controller_file`` (a user's plant
and controller; empty: the params file's, by default the wafer stage and Cexp).
"""

from pathlib import Path

#: The rig's publishing nodes (their default ``min_subscribers``: config/rig.yaml).
LOCKSTEP = ("plant_node", "controller_node", "excitation_node")
#: The publishers of the block topics the identification node listens to.
BLOCK_PUBLISHERS = ("controller_node", "excitation_node")


class NodeFailedError(RuntimeError):
    """A node of the launch exited with a non-zero status (the launch exits 1)."""


def _min_subscribers(params_file: str, node: str) -> int:
    """``min_subscribers`` of ``node`` in the params file (the node's default if absent)."""
    import yaml

    defaults = {"plant_node": 1, "controller_node": 2, "excitation_node": 2}
    doc = yaml.safe_load(Path(params_file).read_text()) or {}
    value = ((doc.get(node) or {}).get("ros__parameters") or {}).get("min_subscribers")
    return int(value) if value is not None else defaults[node]


def generate_launch_description():
    # imported here so the file can be inspected without a ROS install (tests do)
    import signal

    from ament_index_python.packages import get_package_share_directory
    from launch import LaunchDescription
    from launch.actions import (
        DeclareLaunchArgument,
        EmitEvent,
        OpaqueFunction,
        RegisterEventHandler,
        SetEnvironmentVariable,
    )
    from launch.event_handlers import OnProcessExit
    from launch.events import Shutdown
    from launch.events.process import SignalProcess
    from launch.substitutions import LaunchConfiguration
    from launch_ros.actions import Node

    from rcrid_nodes.launch_args import rig_arguments
    from rcrid_nodes.ros_env import dds_variables

    config = Path(get_package_share_directory("rcrid_nodes")) / "config"
    args = [
        *rig_arguments(config),
        DeclareLaunchArgument("results_dir", default_value="",
                              description="results folder ('' = results/<bag_name>)"),
        DeclareLaunchArgument("config", default_value="", description="pipeline config YAML"),
        DeclareLaunchArgument("live_view", default_value="false",
                              description="serve the Foxglove live view on 127.0.0.1"),
        DeclareLaunchArgument("live_view_port", default_value="8765",
                              description="live view port (0 = any free port)"),
    ]
    env = [  # DDS on 127.0.0.1 only, as for every process rcrid starts
        *(SetEnvironmentVariable(k, v) for k, v in dds_variables().items()),
    ]

    def nodes(context):
        params = LaunchConfiguration("params_file").perform(context)
        bag_name = LaunchConfiguration("bag_name").perform(context)
        output_dir = LaunchConfiguration("output_dir").perform(context)
        results = LaunchConfiguration("results_dir").perform(context) or f"results/{bag_name}"
        extra = {n: ({"min_subscribers": _min_subscribers(params, n) + 1}
                     if n in BLOCK_PUBLISHERS else {}) for n in LOCKSTEP}
        for node, name in (("plant_node", "plant_file"), ("controller_node", "controller_file")):
            value = LaunchConfiguration(name).perform(context)
            if value:  # else the params file's
                extra[node][name] = value
        identification = Node(
            package="rcrid_nodes", executable="identification_node", name="identification",
            output="screen",
            parameters=[{"results_dir": results, "exit_when_done": True,
                         "source": str(Path(output_dir) / bag_name),
                         "config": LaunchConfiguration("config"),
                         "live_view": LaunchConfiguration("live_view"),
                         "live_view_port": LaunchConfiguration("live_view_port")}])
        recorder = Node(package="rcrid_nodes", executable="recorder_node", name="recorder_node",
                        output="screen",
                        parameters=[params, {"output_dir": output_dir, "bag_name": bag_name}])
        rig = {
            "controller_node": Node(package="rcrid_nodes", executable="controller_node",
                                    name="controller_node", output="screen",
                                    parameters=[params, extra["controller_node"]]),
            "excitation_node": Node(package="rcrid_nodes", executable="excitation_node",
                                    name="excitation_node", output="screen",
                                    parameters=[params, extra["excitation_node"],
                                                {"plan_file": LaunchConfiguration("plan_file")}]),
            "plant_node": Node(package="sim_plant", executable="plant_node", name="plant_node",
                               output="screen", parameters=[params, extra["plant_node"]]),
        }
        finished: set[str] = set()

        def fail(label, event):
            raise NodeFailedError(f"{label} exited with status {event.returncode}")

        def on_lockstep_exit(label):
            def handler(event, _context):
                if event.returncode != 0:
                    fail(label, event)
                finished.add(label)
                if finished >= set(LOCKSTEP):  # plan complete: the recorder finalises
                    return [EmitEvent(event=SignalProcess(
                        signal_number=signal.SIGINT,
                        process_matcher=lambda proc: proc is recorder))]
                return []
            return handler

        def on_recorder_exit(event, _context):
            if event.returncode != 0:
                fail("recorder_node", event)
            return []

        def on_identification_exit(event, _context):
            if event.returncode != 0:
                fail("identification_node", event)
            return [EmitEvent(event=Shutdown(reason="identification published its results"))]

        handlers = [RegisterEventHandler(OnProcessExit(target_action=action,
                                                       on_exit=on_lockstep_exit(label)))
                    for label, action in rig.items()]
        handlers += [
            RegisterEventHandler(OnProcessExit(target_action=recorder, on_exit=on_recorder_exit)),
            RegisterEventHandler(OnProcessExit(target_action=identification,
                                               on_exit=on_identification_exit)),
        ]
        return [*handlers, identification, recorder, *rig.values()]

    return LaunchDescription([*args, *env, OpaqueFunction(function=nodes)])
