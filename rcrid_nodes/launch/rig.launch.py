"""The lockstep rig under ``ros2 launch rcrid_nodes rig.launch.py`` on a full ROS install.

Same four processes and parameters as ``rcrid experiment`` (rcrid_nodes/experiment.py).
Starting them together is safe: the plant sends y[0] only when controller, excitation and
recorder subscribe to /stage/y, and plan / controller are latched.  When the plant exits
(plan complete, all its messages acknowledged) the launch shuts down after a short grace
period, which sends SIGINT to the recorder so it finalises the bag.  Any node exiting with
an error shuts the launch down too.

Arguments: plan_file, params_file, output_dir, bag_name (default rcrid_<date>_<time>),
plant_file and controller_file (a user's plant and controller; empty: the params file's,
by default the built-in wafer stage and Cexp).
Example: ``ros2 launch rcrid_nodes rig.launch.py plan_file:=/path/short_plan.yaml``.
"""

from pathlib import Path


def generate_launch_description():
    # imported here so the file can be inspected without a ROS install (tests do)
    from ament_index_python.packages import get_package_share_directory
    from launch import LaunchDescription
    from launch.actions import (
        EmitEvent,
        OpaqueFunction,
        RegisterEventHandler,
        SetEnvironmentVariable,
        TimerAction,
    )
    from launch.event_handlers import OnProcessExit
    from launch.events import Shutdown
    from launch.substitutions import LaunchConfiguration
    from launch_ros.actions import Node

    from rcrid_nodes.launch_args import rig_arguments
    from rcrid_nodes.ros_env import dds_variables

    config = Path(get_package_share_directory("rcrid_nodes")) / "config"
    params = LaunchConfiguration("params_file")
    args = rig_arguments(config)
    env = [  # DDS on 127.0.0.1 only, as for every process rcrid starts
        *(SetEnvironmentVariable(k, v) for k, v in dds_variables().items()),
    ]
    def given(context, name):
        """``{name: value}`` when the launch argument is set (else the params file's)."""
        value = LaunchConfiguration(name).perform(context)
        return [{name: value}] if value else []

    def shutdown_on_exit(target, label, grace):
        return RegisterEventHandler(OnProcessExit(
            target_action=target,
            on_exit=[TimerAction(period=grace, actions=[
                EmitEvent(event=Shutdown(reason=f"{label} exited"))])]))

    def nodes(context):
        recorder = Node(package="rcrid_nodes", executable="recorder_node",
                        name="recorder_node", output="screen",
                        parameters=[params, {"output_dir": LaunchConfiguration("output_dir"),
                                             "bag_name": LaunchConfiguration("bag_name")}])
        controller = Node(package="rcrid_nodes", executable="controller_node",
                          name="controller_node", output="screen",
                          parameters=[params, *given(context, "controller_file")])
        excitation = Node(package="rcrid_nodes", executable="excitation_node",
                          name="excitation_node", output="screen",
                          parameters=[params, {"plan_file": LaunchConfiguration("plan_file")}])
        plant = Node(package="sim_plant", executable="plant_node", name="plant_node",
                     output="screen", parameters=[params, *given(context, "plant_file")])
        return [
            recorder, controller, excitation, plant,
            # plan complete (or a node failed): stop the rest; the recorder finalises on SIGINT
            shutdown_on_exit(plant, "plant_node", 2.0),
            shutdown_on_exit(controller, "controller_node", 2.0),
            shutdown_on_exit(excitation, "excitation_node", 2.0),
            shutdown_on_exit(recorder, "recorder_node", 0.0),  # nothing is kept without it
        ]

    return LaunchDescription([*args, *env, OpaqueFunction(function=nodes)])
