"""Bag replay without ROS: read a rosbag2 (MCAP or sqlite3) and yield its raw messages on the recorded timing."""

from __future__ import annotations

from tdcr.replay.player import BagMessage, BagPlayer, BagTopic, PlaybackOptions

__all__ = ["BagMessage", "BagPlayer", "BagTopic", "PlaybackOptions"]
