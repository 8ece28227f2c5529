"""``python -m waterseg.ros2``: the ROS 2 node (see :mod:`waterseg.ros2.node`)."""

import sys

from waterseg.ros2.node import main

sys.exit(main())
