"""The one topic table (rcrid_nodes.topics) and the rclpy profiles qos.py builds from it."""

from __future__ import annotations

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from rcrid_nodes import qos, topics
from rcrid_nodes.topics import JOINT_STATE, SAMPLE_ROLES, SAMPLES, by_name, by_role


def test_sample_topics_follow_any_stage_md():
    # docs/any_stage.md, "Messages of the rig"
    want = {"/stage/y": ("y", "position"), "/stage/u": ("u", "effort"),
            "/excitation/r1": ("r1", "effort"), "/excitation/r2": ("r2", "position")}
    assert {t.name: (t.role, t.field) for t in SAMPLES} == want
    assert all(t.msgtype == JOINT_STATE and t.is_sample and not t.is_latched for t in SAMPLES)
    assert tuple(t.role for t in SAMPLES) == SAMPLE_ROLES == ("y", "u", "r1", "r2")
    # bags written before JointState
    assert {t.name: t.legacy_type.split("/")[-1] for t in SAMPLES} == {
        "/stage/y": "PointStamped", "/stage/u": "Vector3Stamped",
        "/excitation/r1": "Vector3Stamped", "/excitation/r2": "PointStamped"}


def test_roles_and_names_are_one_table():
    for t in topics.TOPICS:
        assert by_role(t.role) is t and by_name(t.name) is t
        assert t.qos in topics.QOS
    # docs/design.md, "Topics": the recorder writes the two blocks, plan and controller
    assert [t.name for t in topics.RECORDED] == [
        "/stage/block", "/excitation/block", "/experiment/plan", "/controller/cexp"]
    assert [t.name for t in topics.SAMPLE_BAG] == [
        "/clock", "/stage/y", "/stage/u", "/excitation/r1", "/excitation/r2",
        "/experiment/plan", "/controller/cexp"]
    assert {t.name: t.carries for t in topics.BLOCKS} == {
        "/stage/block": ("y", "u"), "/excitation/block": ("r2", "r1")}
    assert all(t.msgtype == "trajectory_msgs/msg/JointTrajectory" for t in topics.BLOCKS)
    assert {t.role for t in topics.TOPICS if t.is_latched} == {"plan", "controller"}


def test_block_length_is_a_tenth_of_a_second_of_samples():
    assert topics.block_samples(4e-4) == 250
    assert topics.block_samples(1e-3) == 100
    assert topics.block_samples(1e-4) == 1000
    assert topics.block_samples(25e-6) == 4000
    assert topics.block_samples(0.1) == topics.block_samples(0.2) == 1


def test_qos_module_is_derived_from_the_table():
    # the profiles as qos.py spelled them before the table (independent literal truth)
    assert qos.EXPERIMENT_QOS == QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=5000,
                                            reliability=ReliabilityPolicy.RELIABLE,
                                            durability=DurabilityPolicy.TRANSIENT_LOCAL)
    assert qos.LATCHED_QOS == QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                                         reliability=ReliabilityPolicy.RELIABLE,
                                         durability=DurabilityPolicy.TRANSIENT_LOCAL)
    assert qos.STATUS_QOS == QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                                        reliability=ReliabilityPolicy.RELIABLE,
                                        durability=DurabilityPolicy.VOLATILE)
    assert qos.LISTENER_QOS == QoSProfile(history=HistoryPolicy.KEEP_ALL,
                                          reliability=ReliabilityPolicy.RELIABLE,
                                          durability=DurabilityPolicy.TRANSIENT_LOCAL)
    assert qos.SAMPLE_TOPICS == (qos.TOPIC_Y, qos.TOPIC_U, qos.TOPIC_R1, qos.TOPIC_R2)
    assert (qos.TOPIC_CLOCK, qos.TOPIC_PLAN, qos.TOPIC_CEXP, qos.TOPIC_STATUS) == (
        "/clock", "/experiment/plan", "/controller/cexp", "/recorder/status")
    assert qos.RECORDED_TOPICS == {t.name: t.msgtype for t in topics.RECORDED}
    for name in qos.RECORDED_TOPICS:
        latched = name in (qos.TOPIC_PLAN, qos.TOPIC_CEXP)
        assert qos.TOPIC_QOS[name] == (qos.LATCHED_QOS if latched else qos.EXPERIMENT_QOS)
        assert qos.READER_QOS[name] == (qos.LATCHED_QOS if latched else qos.LISTENER_QOS)
