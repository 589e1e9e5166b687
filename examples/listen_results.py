"""Receive the identification node's results over ROS 2 and print them.

The node publishes on latched topics (docs/results_format.md), so this can start before,
during or after the run. Only standard messages are used; ``result_msgs.messages_to_results``
turns them back into the summary and arrays of the results files.

Usage (with the rig or a player running on the same ROS domain)::

    python examples/listen_results.py [--timeout 600]
"""

from __future__ import annotations

import argparse
import time

import rclpy
from diagnostic_msgs.msg import DiagnosticArray

from rcrid_nodes import result_msgs
from rcrid_nodes.qos import LATCHED_QOS


def main() -> None:
    """Subscribe to every result topic and the status; print when the results are complete."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--timeout", type=float, default=600.0)
    args = parser.parse_args()
    rclpy.init()
    node = rclpy.create_node("rcrid_results_listener")
    got: dict = {}
    for topic, msg_type in result_msgs.RESULT_TOPICS.items():
        node.create_subscription(msg_type, topic, lambda m, t=topic: got.__setitem__(t, m), LATCHED_QOS)
    node.create_subscription(DiagnosticArray, result_msgs.TOPIC_STATUS,
                             lambda m: print("status:", m.status[0].message), LATCHED_QOS)
    deadline = time.monotonic() + args.timeout
    while len(got) < len(result_msgs.RESULT_TOPICS) and time.monotonic() < deadline:
        rclpy.spin_once(node, timeout_sec=0.2)
    if len(got) == len(result_msgs.RESULT_TOPICS):
        summary, arrays = result_msgs.messages_to_results(got)
        print(f"gamma {summary['gamma']:.4g}  J(P^,Cexp) {summary['J_nominal']:.4g}  "
              f"bound {summary['J_bound']:.4g}  J_WC {summary['J_wc']:.4g}")
        print(f"P^: {arrays['P_hat_A'].shape[0]} states; bounds on {arrays['f_grid'].size} frequencies")
    else:
        print("no complete results before the timeout")
    node.destroy_node()
    rclpy.try_shutdown()


if __name__ == "__main__":
    main()
