"""The run roster (nodes/roster.py) without DDS: a node that keeps adding publishers on a run's topic is
still reported, once."""

from types import SimpleNamespace

from space_stable_ins.nodes.roster import RunRoster


class _Node:
    """The few rclpy.Node calls the roster makes; the publishers of /ssins/imu are set by the test."""

    def __init__(self):
        self.publishers, self.infos, self.errors = [], [], []

    def create_publisher(self, *_a):
        return SimpleNamespace(publish=lambda _m: None)

    def create_subscription(self, *_a):
        return None

    def create_timer(self, *_a, **_k):
        return None

    def get_publishers_info_by_topic(self, _topic):
        return self.infos

    def get_name(self):
        return "sensor_simulator"

    def get_logger(self):
        return SimpleNamespace(error=self.errors.append)


def test_a_foreign_node_adding_publishers_at_every_check_is_reported_once(monkeypatch):
    clock = [0.0]
    monkeypatch.setattr("space_stable_ins.nodes.roster.time.monotonic", lambda: clock[0])
    node = _Node()
    roster = RunRoster(node, "", watch=["/ssins/imu"], persist_s=2.0, members=[])
    pub = SimpleNamespace(node_name="sensor_simulator", node_namespace="/")
    reported = []
    roster.on_foreign = reported.append
    for i in range(10):                              # 0.5-s checks; the copycat adds one more each time
        node.infos = [pub] + [SimpleNamespace(node_name="copycat", node_namespace="/")] * (i + 1)
        roster.check()
        clock[0] += 0.5
    assert len(reported) == 1, reported
    assert "foreign /copycat" in reported[0] and len(node.errors) == 1
