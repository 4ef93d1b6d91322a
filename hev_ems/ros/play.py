"""``hev-ems play``: publish a bag's recorded inputs to a running supervisor (rclpy).

Only the input topics are played (the four inputs under the relative names the supervisor
subscribes to, and a clock); the recorded outputs (``engine_on``, ``motor_power``,
``plan/battery_energy``, ``/diagnostics``) never are, so they cannot collide with the live
supervisor's. Messages go out in log-time order, paced by their log times divided by ``rate``
(0: as fast as possible). The clock (``clock``):

- ``recorded`` (default): the bag's own ``/clock`` messages, as ``ros2 bag play FILE --topics
  /clock /horizon/velocity /horizon/gear /horizon/power_request /battery_state``;
- ``generated``: a ``/clock`` made from the log times, as ``ros2 bag play FILE --clock --topics
  /horizon/velocity /horizon/gear /horizon/power_request /battery_state``;
- ``none``: the four inputs only; a supervisor on ``use_sim_time:=true`` then never gets a
  clock and does not check input ages.

``loops`` > 1 plays the bag again from its start (``ros2 bag play --loop``): the clock jumps
back at each new pass, and the supervisor resets its state and counts the jump. Playing starts
once the supervisor subscribes to all four inputs and its ``/diagnostics`` (a heartbeat)
reach the player; its answers there are counted.
"""

from __future__ import annotations

import math
import sys
import threading
import time
import types
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from hev_ems.ros import env

env.configure()

from rclpy.duration import Duration  # noqa: E402
from rclpy.node import Node  # noqa: E402
from rclpy.qos import QoSProfile, ReliabilityPolicy  # noqa: E402

from hev_ems import messages as msgs  # noqa: E402
from hev_ems.bag import BagReader  # noqa: E402
from hev_ems.errors import ConfigError, HevEmsError  # noqa: E402
from hev_ems.ros.convert import message_class, to_ros  # noqa: E402
from hev_ems.ros.entry import (  # noqa: E402
    StopRequested,
    close,
    ros_session,
    spin_in_background,
)

QOS = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
DATA_TOPICS = tuple(t for t in msgs.INPUT_TOPICS if t != '/clock')
CLOCKS = ('recorded', 'generated', 'none')
CLOCK_QOS = QoSProfile(depth=1, reliability=ReliabilityPolicy.BEST_EFFORT)
QUIET_S = 3.0
"""After playing, the answers still missing are waited for until none came for this long [s]
(a supervisor answers within its time budget, 0.1 s by default)."""


class PlayError(HevEmsError, RuntimeError):
    """The bag cannot be played: no supervisor subscribed in time, or nothing to play."""


@dataclass(frozen=True, kw_only=True, slots=True)
class Played:
    """One message to publish: the topic as the supervisor names it, log time, plain data."""

    topic: str
    log_time_ns: int
    message: dict[str, Any]


def node_topic(bag_name: str) -> str:
    """The name a node uses for a bag topic: relative, except the absolute /clock."""
    name = bag_name.lstrip('/')
    return name if name in msgs.TOPIC_TYPES else '/' + name


def plain_of(decoded: Any) -> Any:
    """A message decoded from a bag (attribute objects) as plain data."""
    if isinstance(decoded, types.SimpleNamespace):
        names = getattr(type(decoded), '__slots__', None) or vars(decoded)
        return {name: plain_of(getattr(decoded, name)) for name in names}
    if isinstance(decoded, (list, tuple)):
        return [plain_of(v) for v in decoded]
    return decoded


def bag_inputs(path: str | Path) -> list[Played]:
    """The bag's input messages in log-time order.

    Raises:
        BagError: the file is not a valid bag.
        PlayError: it holds no step to play: none of the input topics, or not every one of
            the four the supervisor plans with (a clock alone, say, would play for nothing).
    """
    reader = BagReader(path)
    wanted = [msgs.bag_topic(t) for t in msgs.INPUT_TOPICS]
    items = [Played(topic=node_topic(m.topic), log_time_ns=m.log_time_ns,
                    message=plain_of(m.message)) for m in reader.messages(wanted)]
    if not items:
        raise PlayError(f'bag {str(path)!r} holds none of the input topics '
                        f'{", ".join(wanted)}')
    present = {item.topic for item in items}
    missing = [msgs.bag_topic(t) for t in DATA_TOPICS if t not in present]
    if missing:
        raise PlayError(f'bag {str(path)!r} holds no recorded steps (no {", ".join(missing)} '
                        'messages): the supervisor plans only with all four inputs, so there '
                        'is nothing to play')
    return items


class BagPlayer(Node):
    """Publishes recorded inputs; counts the supervisor's answers on /diagnostics."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__('hev_ems_bag_player', **kwargs)
        self._pubs = {t: self.create_publisher(message_class(msgs.TOPIC_TYPES[t]), t,
                                               CLOCK_QOS if t == '/clock' else QOS)
                      for t in msgs.INPUT_TOPICS}
        self._lock = threading.Lock()
        self.answered: set[str] = set()
        self.answer_count = 0
        self.heard = threading.Event()  # any /diagnostics: the answers reach this player
        self._rejected: dict[str, int] = {}  # the newest heartbeat's rejected[reason] counts
        self._rejected_before: dict[str, int] = {}
        self.create_subscription(message_class(msgs.TOPIC_TYPES['/diagnostics']),
                                 '/diagnostics', self._on_diagnostics, QOS)

    def _on_diagnostics(self, message: Any) -> None:
        self.heard.set()
        values = msgs.diagnostic_values(message)
        if values.get('heartbeat') == 'true':
            with self._lock:
                self._rejected = {k[len('rejected['):-1]: int(v) for k, v in values.items()
                                  if k.startswith('rejected[') and v.isdigit()}
        stamp = values.get('input_stamp', '')
        if stamp:
            with self._lock:
                self.answered.add(stamp)
                self.answer_count += 1

    def answers(self) -> int:
        """Steps the supervisor has answered so far (each pass of a loop counts)."""
        with self._lock:
            return self.answer_count

    def subscribed(self) -> bool:
        """Whether every input publisher has a matched subscription."""
        return all(self._pubs[t].get_subscription_count() > 0 for t in DATA_TOPICS)

    def wait_for_subscribers(self, timeout_s: float) -> bool:
        """Wait until the supervisor subscribes to all four inputs; False on timeout."""
        deadline = time.monotonic() + timeout_s
        while not self.subscribed():
            if time.monotonic() > deadline:
                return False
            time.sleep(0.01)
        return True

    def rejections(self) -> dict[str, int]:
        """Inputs the supervisor rejected since this play began, by reason (its heartbeats)."""
        with self._lock:
            now, before = dict(self._rejected), dict(self._rejected_before)
        return {k: n - before.get(k, 0) for k, n in sorted(now.items()) if n > before.get(k, 0)}

    def wait_for_answers(self, steps: int, timeout_s: float, quiet_s: float = QUIET_S) -> int:
        """Wait for the answers to the last steps played; returns the answers counted.

        Ends when ``steps`` are answered, when no new answer came for ``quiet_s`` [s] (a step
        the supervisor skipped, as at a clock jump, is never answered), or after
        ``timeout_s`` [s].
        """
        deadline = time.monotonic() + timeout_s
        count = self.answers()
        heard = time.monotonic()
        while count < steps:
            now = time.monotonic()
            if now >= deadline or now - heard >= quiet_s:
                break
            time.sleep(0.01)
            if self.answers() != count:
                count, heard = self.answers(), time.monotonic()
        return count

    def play(self, items: Sequence[Played], rate: float = 1.0, clock: str = 'recorded',
             loops: int = 1) -> int:
        """Publish the messages, paced by log time / rate (rate 0: no pacing); returns steps.

        Args:
            items: the bag's inputs (:func:`bag_inputs`).
            rate: playback speed, a multiple of real time (0: no pacing).
            clock: 'recorded', 'generated' or 'none' (see the module docstring).
            loops: passes over the bag (0: until interrupted).
        """
        if not (math.isfinite(rate) and rate >= 0.0):
            raise ConfigError(f'rate = {rate!r} must be a finite number >= 0')
        if clock not in CLOCKS:
            raise ConfigError(f'clock = {clock!r}; allowed: {", ".join(CLOCKS)}')
        if not (isinstance(loops, int) and loops >= 0):
            raise ConfigError(f'loops = {loops!r} must be an integer >= 0 (0: forever)')
        first_ns = items[0].log_time_ns if items else 0
        steps = 0
        done = 0
        with self._lock:  # count this play's answers only
            self.answered.clear()
            self.answer_count = 0
            self._rejected_before = dict(self._rejected)
        while loops == 0 or done < loops:
            started = time.monotonic()
            last_clock_ns: int | None = None
            for item in items:
                if rate > 0.0:
                    delay = (started + (item.log_time_ns - first_ns) * 1e-9 / rate
                             - time.monotonic())
                    if delay > 0.0:
                        time.sleep(delay)
                if item.topic == '/clock' and clock != 'recorded':
                    continue
                if clock == 'generated' and item.log_time_ns != last_clock_ns:
                    last_clock_ns = item.log_time_ns
                    self._pubs['/clock'].publish(to_ros(msgs.clock(item.log_time_ns * 1e-9),
                                                        msgs.TOPIC_TYPES['/clock']))
                self._pubs[item.topic].publish(to_ros(item.message,
                                                      msgs.TOPIC_TYPES[item.topic]))
                steps += item.topic == 'battery_state'
            done += 1
        for topic in DATA_TOPICS:
            self._pubs[topic].wait_for_all_acked(Duration(seconds=5.0))
        return steps


HEAR_S = 5.0
"""How long the player waits to hear the supervisor's /diagnostics before playing [s]."""
SETTLE_S = 0.5
"""Pause after the supervisor's subscriptions match, before the first message (as ``ros2 bag
play --delay``): discovery is not symmetric, and the supervisor's readers may not yet know
this player's writers when the player already sees them."""


def run(path: str | Path, rate: float = 1.0, wait_timeout_s: float = 30.0,
        clock: str = 'recorded', loops: int = 1) -> int:
    """Play a bag to a supervisor in this ROS domain (owns rclpy init and shutdown).

    Returns:
        0 when the supervisor answered every step (or playing was interrupted: SIGINT ends a
        ``--loop`` that runs forever), 1 otherwise.

    Raises:
        BagError: the file is not a valid bag.
        PlayError: the bag holds no step to play (before anything is published), or no
            supervisor subscribed within ``wait_timeout_s``.
        KeyboardInterrupt: SIGINT or SIGTERM before playing began.
    """
    items = bag_inputs(path)
    with ros_session():
        node = executor = None
        try:
            node = BagPlayer()
            executor, _ = spin_in_background(node)
            return _play(node, items, path, rate, wait_timeout_s, clock, loops)
        finally:
            close(executor, node)


def _play(node: BagPlayer, items: Sequence[Played], path: str | Path, rate: float,
          wait_timeout_s: float, clock: str, loops: int) -> int:
    """:func:`run` once the player spins: wait, play, count the answers, summarise."""
    if not node.wait_for_subscribers(wait_timeout_s):
        raise PlayError(
            f'no supervisor subscribed to {", ".join(DATA_TOPICS)} within '
            f'{wait_timeout_s:g} s (start it first: hev_ems_supervisor --ros-args -p '
            'use_sim_time:=true, in the same ROS_DOMAIN_ID)')
    # The supervisor's /diagnostics writer may not know this player's reader yet either: the
    # answers it sends before then are lost, and a play would count them as unanswered. Its
    # heartbeat (1 Hz by default) says they arrive.
    if not node.heard.wait(min(HEAR_S, wait_timeout_s)):
        print(f'hev-ems: warning: no /diagnostics from the supervisor within '
              f'{min(HEAR_S, wait_timeout_s):g} s (its heartbeat is 1 Hz by default); playing '
              'anyway, the answers sent before they reach this player go uncounted',
              file=sys.stderr)
    time.sleep(SETTLE_S)
    started = time.perf_counter()
    try:
        steps = node.play(items, rate, clock, loops)
    except (KeyboardInterrupt, StopRequested):
        print(f'stopped; the supervisor answered {node.answers()} steps')
        return 0
    node.wait_for_answers(steps, wait_timeout_s)
    print(f'played {len(items) * loops} messages ({steps} steps) of {path} in '
          f'{time.perf_counter() - started:.1f} s; the supervisor answered '
          f'{node.answers()} of {steps} steps')
    if node.answers() < steps:
        _say_why(node.rejections())
    return 0 if steps > 0 and node.answers() >= steps else 1


def _say_why(rejected: dict[str, int]) -> None:
    """A warning line naming the inputs the supervisor rejected (if its heartbeat said so)."""
    if not rejected:
        return
    counts = ', '.join(f'{reason} x{n}' for reason, n in rejected.items())
    hint = (' (stale inputs: the supervisor runs on its own clock, or its clock is ahead of the '
            "bag's after an earlier play; start it with use_sim_time:=true, or afresh)"
            if any('stale' in reason for reason in rejected) else '')
    print(f'hev-ems: warning: the supervisor rejected inputs during the play: {counts}{hint}',
          file=sys.stderr)
