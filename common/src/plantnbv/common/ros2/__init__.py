"""ROS 2 without ROS: plantnbv data as ROS 2 topics over rmw_zenoh's Zenoh wire format.

* :mod:`.types` — message definitions, CDR and REP-2011 type hashes (``rosbags``);
* :mod:`.wire` — key expressions, sample attachments, gids, liveliness tokens, QoS strings;
* :mod:`.participant` — :class:`Ros2Node`: a ROS 2 node made of Zenoh entities;
* :mod:`.convert` — plantnbv messages ⇄ ROS 2 messages (pure functions);
* :mod:`.mirror` — :class:`Ros2Mirror`: a node's output republished as ROS 2 topics (``--ros2``).

docs/ros2.md describes the format, the topics and how to run next to ``rmw_zenohd``.
"""

from plantnbv.common.ros2.errors import Ros2Error

__all__ = ["Ros2Error"]
