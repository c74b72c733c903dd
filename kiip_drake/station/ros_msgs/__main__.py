"""``python -m kiip_drake.station.ros_msgs``: generates the message packages (when not yet
generated for the current definitions) and prints the directory that holds them."""

from kiip_drake.station._rospy_path import import_ros
from kiip_drake.station.ros_msgs import PACKAGES

if __name__ == "__main__":
    modules = import_ros(*(f"{p}.msg" for p in PACKAGES))
    print(modules[0].__file__.rsplit("/actionlib_msgs/", 1)[0])
