"""Every test run sets its own DDS environment: discovery on loopback and a ROS domain of its
own (the project's one allocator, ``rosenv.pid_domain_id``), whatever the shell had."""

import os

from fe_strategy_ros.nodes.rosenv import pid_domain_id

os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
os.environ["ROS_DOMAIN_ID"] = str(pid_domain_id())
os.environ.pop("ROS_STATIC_PEERS", None)  # no test ever talks to another machine
