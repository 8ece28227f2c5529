"""ROS 2: the messages waterseg publishes (pure conversion, :mod:`waterseg.ros2.messages`, shared by the
bag writer ``--out-bag`` and the node) and the node itself (``python -m waterseg.ros2``,
:mod:`waterseg.ros2.node`). Nothing here imports rclpy at import time: only the node's ``main`` needs it.

Layer: outputs. It imports from its own layer and the ones below (core, building blocks, inputs and results,
algorithms, pipelines and tasks); never from above (tests/test_architecture.py's LAYERS).
"""
