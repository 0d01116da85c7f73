"""What every node of the RRSA HIL graph shares about its messages, and no message types.

The graph uses standard ROS 2 messages only (sensor_msgs, geometry_msgs, trajectory_msgs,
rosgraph_msgs, diagnostic_msgs): this package defines no .msg files, despite its name. It holds
the interface contract (:mod:`rrsa_msgs_py.contract`: names, topics, QoS, CDR layouts, readers,
builders), the time base, the parameter dataclasses' machinery, exit codes and the lockstep node
base.
"""
