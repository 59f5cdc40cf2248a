"""kstpy: an asyncio client for the KUKA Sunrise Toolbox (KST 1.7) TCP protocol.

The driver knows the wire protocol (:mod:`kstpy.protocol`), the connection
(:mod:`kstpy.connection`), the robot API (:mod:`kstpy.robot`) and what the robot
is (:mod:`kstpy.models`). It knows nothing of learning control.
"""
