"""ROS 2 nodes of the race graph: plant_simulator, strategists, mcap_recorder (docs/ros_graph.md).

The nodes are thin: parameters, QoS, topics and wiring. Every computation is a call into the
numeric core (:mod:`fe_strategy_ros.plant`, :mod:`fe_strategy_ros.strategies`, ...).
"""
