"""The arm service: named arm goals -> joint waypoints through the IK of ``protocol.robot``.

Public API (the rest is private to the package):

- :class:`ArmConfig`: the one typed config (poses, speeds, force, tolerances, timeouts).
- :class:`ArmExecutor`: one goal at a time, accepted -> moving -> done | failed(reason); pure.
- :func:`plan_goal`, :class:`GoalRefused`: a goal's plan, or why there is none; pure.
- :func:`T_base_camera`, :func:`T_base_tcp`: camera and tool poses in base_link from joint
  angles; :func:`camera_pose_q`: the joint angles of youbot1's named camera poses.
- ``services.arm.service``: the ``handover arm`` process (``add_arguments``, ``run``).
"""

from protocol.robot import T_base_camera  # the robot description's, part of this API

from .config import ArmConfig
from .executor import ArmExecutor, Output
from .geometry import T_base_tcp, clearance, tcp_for_camera
from .goals import GoalRefused, Plan, camera_pose_q, plan_goal

__all__ = [
    "ArmConfig",
    "ArmExecutor",
    "GoalRefused",
    "Output",
    "Plan",
    "T_base_camera",
    "T_base_tcp",
    "camera_pose_q",
    "clearance",
    "plan_goal",
    "tcp_for_camera",
]
