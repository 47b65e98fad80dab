"""The driving node: depth frames in, ``/cmd_vel`` out, over DDS as a ROS 2 node would, with stops.

It reads the newest depth frame (older ones waiting in the reader are dropped: the robot acts on
what it sees now), asks :class:`~torchrl_explore.deploy.policy.DepthPolicy` and publishes the
Twist (or TwistStamped, stamped like the frame). It publishes the zero Twist instead, and logs
why, on the rules of :mod:`~torchrl_explore.deploy.safety`: a stale stream (repeated every
``stale_after`` while it lasts), a near obstacle or blank frame, SIGINT / SIGTERM (its last
message), and a frame it cannot read (then it exits with that error). A frame's age is counted
from its arrival, not its header stamp: a robot's clock need not be this machine's.

Each stop and each return to driving is logged once (``logging``, logger ``torchrl_explore.drive``),
not every frame.
"""

from __future__ import annotations

import logging
import signal
import threading
import time
from dataclasses import dataclass, field
from statistics import median

import numpy as np

from .dds import (
    DDSException, DataReader, DataWriter, DomainParticipant, Image, InstanceState, ReadCondition, SampleState,
    Topic, Twist, TwistStamped, ViewState, WaitSet, command_qos, dds_topic, duration, sensor_qos, take_valid,
    twist_sample, twist_stamped_sample,
)
from .drive_bag import BASE_FRAME
from .policy import STOP, DeployError, DepthPolicy
from .safety import BAD_FRAME, EXIT, SIGNAL, STALE, SafetyConfig, frame_stop

log = logging.getLogger("torchrl_explore.drive")

#: How often the loop wakes without frames (to notice a stale stream or a signal), seconds.
TICK = 0.05
#: The largest DDS domain id (ROS 2's limit; the UDP port numbers run out beyond it).
MAX_DOMAIN_ID = 232


@dataclass
class NodeStats:
    """What a run of the node did; ``latencies_ms`` is frame taken -> Twist written, per frame."""

    frames: int = 0
    dropped: int = 0
    """Frames replaced in the reader by a newer one before the node took them."""
    commands: int = 0
    stops: dict = field(default_factory=dict)
    latencies_ms: list = field(default_factory=list)

    def summary(self) -> str:
        lat = self.latencies_ms
        timing = (f"frame-in to Twist-out median {median(lat):.2f} ms, p90 {np.percentile(lat, 90):.2f} ms"
                  if lat else "no frames")
        return (f"drive: {self.frames} frames ({self.dropped} skipped for a newer one), {self.commands} "
                f"policy commands, stops {self.stops or 'none'}; {timing}")


class DriveNode:
    """A DDS participant that drives ``policy`` from a depth topic and publishes ``/cmd_vel``.

    Args:
        policy: the policy and its camera / speed settings.
        depth_topic: ROS 2 topic of ``sensor_msgs/msg/Image`` depth frames.
        cmd_vel_topic: ROS 2 topic to publish the commands on.
        stamped: publish ``geometry_msgs/msg/TwistStamped`` (ROS 2 Jazzy's Turtlebot stack)
            instead of ``Twist`` (Humble and earlier).
        domain_id: the DDS domain, ROS 2's ``ROS_DOMAIN_ID``.
        safety: thresholds of the stop rules.

    Raises:
        DeployError: a topic name that is not a ROS 2 name.
    """

    def __init__(self, policy: DepthPolicy, *, depth_topic: str = "/camera/depth/image_raw",
                 cmd_vel_topic: str = "/cmd_vel", stamped: bool = False, domain_id: int = 0,
                 safety: SafetyConfig = SafetyConfig()):
        self.policy = policy
        self.depth_topic, self.cmd_vel_topic = depth_topic, cmd_vel_topic
        self.stamped = stamped
        self.safety = safety
        self.stats = NodeStats()
        if not 0 <= domain_id <= MAX_DOMAIN_ID:
            raise DeployError(f"--domain-id {domain_id}: a DDS domain id is 0 to {MAX_DOMAIN_ID}")
        try:
            self._participant = DomainParticipant(domain_id)
        except DDSException as exc:
            raise DeployError(f"cannot join DDS domain {domain_id} ({exc}); check CYCLONEDDS_URI") from None
        images = Topic(self._participant, dds_topic(depth_topic), Image, qos=sensor_qos())
        commands = Topic(self._participant, dds_topic(cmd_vel_topic), TwistStamped if stamped else Twist,
                         qos=command_qos())
        self._reader = DataReader(self._participant, images, qos=sensor_qos())
        self._writer = DataWriter(self._participant, commands, qos=command_qos())
        self._waitset = WaitSet(self._participant)
        self._waitset.attach(ReadCondition(self._reader, SampleState.NotRead | ViewState.Any | InstanceState.Any))
        self._stopped_for: str | None = None
        self._last_stop_sent = -float("inf")

    def run(self, stop: threading.Event | None = None, handle_signals: bool = False) -> NodeStats:
        """Drive until ``stop`` is set or, with ``handle_signals``, SIGINT / SIGTERM arrives.

        The last message published is always a stop, delivered (acknowledged by the reliable
        readers, up to 1 s) before this returns.

        Raises:
            DatasetError / DeployError: a frame the policy cannot read (after publishing a stop).
        """
        stop = stop or threading.Event()
        received = []
        previous = {}
        if handle_signals:
            def on_signal(signum, _frame):
                received.append(signal.Signals(signum).name)
                stop.set()

            previous = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
        log.info(f"driving {self.policy.policy_file} from {self.depth_topic} to {self.cmd_vel_topic} "
                 f"({'TwistStamped' if self.stamped else 'Twist'})")
        last_frame = time.monotonic()
        try:
            while not stop.is_set():
                self._waitset.wait(duration(seconds=TICK))
                woke = time.perf_counter()
                samples = take_valid(self._reader)
                if samples:
                    last_frame = time.monotonic()
                    self.stats.dropped += len(samples) - 1
                    self._drive(samples[-1], woke)
                elif time.monotonic() - last_frame > self.safety.stale_after:
                    self._stop(STALE, f"no depth frame on {self.depth_topic} for "
                                      f"{time.monotonic() - last_frame:.1f} s", repeat=True)
        except ValueError as exc:  # DatasetError / DeployError: a frame the policy cannot read
            self._stop(BAD_FRAME, str(exc))
            raise
        finally:
            if stop.is_set():
                self._stop(SIGNAL, f"{received[0] if received else 'stop requested'}: the last message is a stop")
            elif self._stopped_for is None:  # any other way out: still end on a stop
                self._stop(EXIT, "the node is exiting")
            self._writer.wait_for_acks(duration(seconds=1))
            for s, handler in previous.items():
                signal.signal(s, handler)
            log.info(self.stats.summary())
        return self.stats

    def _drive(self, sample: Image, woke: float) -> None:
        if not isinstance(sample.data, bytes):  # cyclonedds' slow sequence path (dds.FAST_IMAGES False)
            sample.data = bytes(sample.data)
        frame = self.policy.frame(sample, where=self.depth_topic)
        stamp_ns = sample.header.stamp.sec * 1_000_000_000 + sample.header.stamp.nanosec
        self.stats.frames += 1
        reason = frame_stop(frame, self.safety)
        if reason:
            nearest = np.nanmin(frame) if np.isfinite(frame).any() else float("nan")
            self._stop(reason, f"nearest valid reading {nearest:.2f} m (stop under {self.safety.stop_distance} m)",
                       stamp_ns=stamp_ns)
        else:
            action = self.policy.act(frame, stamp_ns / 1e9)
            self._publish(*action.twist, stamp_ns)
            self.stats.commands += 1
            if self._stopped_for is not None:
                log.info(f"driving again after the {self._stopped_for} stop")
                self._stopped_for = None
        self.stats.latencies_ms.append(1e3 * (time.perf_counter() - woke))

    def _stop(self, reason: str, detail: str, stamp_ns: int | None = None, repeat: bool = False) -> None:
        """Publish the zero Twist; log it when the reason changes (``repeat``: every ``stale_after``)."""
        now = time.monotonic()
        if repeat and reason == self._stopped_for and now - self._last_stop_sent < self.safety.stale_after:
            return
        self._publish(*STOP, stamp_ns if stamp_ns is not None else time.time_ns())
        self.policy.rest()
        self._last_stop_sent = now
        self.stats.stops[reason] = self.stats.stops.get(reason, 0) + 1
        if reason != self._stopped_for:
            log.warning(f"stop ({reason}): {detail}")
            self._stopped_for = reason

    def _publish(self, linear: float, angular: float, stamp_ns: int) -> None:
        self._writer.write(twist_stamped_sample(linear, angular, stamp_ns, BASE_FRAME) if self.stamped
                           else twist_sample(linear, angular))


def run_node(policy: DepthPolicy, **options) -> NodeStats:
    """Run a :class:`DriveNode` until SIGINT / SIGTERM (the ``drive`` command)."""
    return DriveNode(policy, **options).run(handle_signals=True)


__all__ = ["DriveNode", "NodeStats", "TICK", "run_node"]
