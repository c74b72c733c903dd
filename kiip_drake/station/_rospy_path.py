"""Imports Debian's ROS 1 Python packages (rospy, rosgraph, rosbag, message modules) into the venv.

They are pure Python and live in ``/usr/lib/python3/dist-packages`` (apt: ros-core,
python3-rospy, python3-sensor-msgs, python3-trajectory-msgs, python3-rosbag). That directory is
*appended* to ``sys.path`` here, and only here, so every package the venv has (numpy, yaml, ...)
is still imported from the venv; only what the venv lacks (rospy and its dependencies) comes from
Debian. Nothing else in kiip_drake touches ``sys.path``.
"""

import importlib
import os
import sys

DEBIAN_DIST_PACKAGES = "/usr/lib/python3/dist-packages"


class RosUnavailable(ImportError):
    """ROS 1's Python packages are not installed."""


def import_ros(*modules: str):
    """Imports and returns the named ROS modules (e.g. ``import_ros("rospy",
    "sensor_msgs.msg")``); raises RosUnavailable saying what to install."""
    if os.path.isdir(DEBIAN_DIST_PACKAGES) and DEBIAN_DIST_PACKAGES not in sys.path:
        sys.path.append(DEBIAN_DIST_PACKAGES)
    try:
        return tuple(importlib.import_module(m) for m in modules)
    except ImportError as e:
        raise RosUnavailable(
            f"cannot import ROS 1 Python module ({e}); install Debian's ROS 1 packages: "
            "apt-get install ros-core python3-rospy python3-sensor-msgs "
            "python3-trajectory-msgs python3-rosbag") from e
