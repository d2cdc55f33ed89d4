"""PublisherWatch over real DDS (two rclpy contexts in this process): a publisher that is gone is said
once, and one that came and went between two polls counts as seen when its messages were heard."""
from __future__ import annotations

import pytest
from support.ros import Peer

from uav_harvest.ros.watch import PublisherWatch

pytestmark = pytest.mark.ros

TOPIC = "/watch_test/chatter"


@pytest.fixture()
def peers():
    watcher, talker = Peer("watch_watcher"), Peer("watch_talker")
    yield watcher, talker
    talker.close()
    watcher.close()


def spin_both(watcher: Peer, talker: Peer, condition, timeout: float = 20.0) -> bool:
    def step() -> bool:
        talker.executor.spin_once(timeout_sec=0.01)
        return condition()
    return watcher.spin_until(step, timeout)


def test_a_publisher_heard_but_never_polled_is_said_gone_once(peers):
    from std_msgs.msg import String

    watcher, talker = peers
    events: list[str] = []
    # A poll period longer than the test: only the explicit check() calls below poll.
    watch = PublisherWatch(watcher.node, TOPIC, "talker", period_s=3600.0,
                           on_lost=lambda: events.append("lost"), on_back=lambda: events.append("back"))
    received: list[str] = []

    def on_message(message) -> None:
        watch.heard()
        received.append(message.data)

    watcher.node.create_subscription(String, TOPIC, on_message, 10)
    publisher = talker.node.create_publisher(String, TOPIC, 10)
    assert spin_both(watcher, talker, lambda: watcher.node.count_subscribers(TOPIC) > 0
                     and talker.node.count_subscribers(TOPIC) > 0)
    assert spin_both(watcher, talker, lambda: (publisher.publish(String(data="hi")), bool(received))[1])
    talker.node.destroy_publisher(publisher)
    assert spin_both(watcher, talker, lambda: watcher.node.count_publishers(TOPIC) == 0)

    watch.check()  # the first poll: the publisher is gone already, but it was heard
    watch.check()
    assert events == ["lost"] and watch.lost

    talker.node.create_publisher(String, TOPIC, 10)
    assert spin_both(watcher, talker, lambda: watcher.node.count_publishers(TOPIC) > 0)
    watch.check()
    assert events == ["lost", "back"] and not watch.lost


def test_without_a_message_nothing_that_was_never_seen_is_said_lost(peers):
    watcher, _ = peers
    events: list[str] = []
    watch = PublisherWatch(watcher.node, TOPIC + "_silent", "nobody", period_s=3600.0,
                           on_lost=lambda: events.append("lost"))
    watch.check()
    assert events == [] and not watch.seen and not watch.lost
