"""The robot: KUKA LBR iiwa 14 R820 with a Robotiq 2F-140-sized gripper, its kinematics and control.

One execution backend shared by every method: IK, joint motion under velocity limits, Cartesian
servoing, the gripper and a pick primitive.
"""
