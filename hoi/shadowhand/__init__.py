"""The ShadowHand (gymnasium-robotics MJCF) as a torch kinematic model and a PyBullet URDF.

    from hoi.shadowhand import ShadowHand
    hand = ShadowHand.load()
    poses = hand.forward_kinematics(palm_trans, palm_rot, hand.couple(q))  # (B, 25, 4, 4)
    hand.keypoints(poses), hand.surface_points(poses), hand.signed_distance(pts, poses)
"""
from hoi.shadowhand.hand import FINGERS, KEYPOINT_NAMES, ShadowHand
from hoi.shadowhand.rotations import axis_angle_to_matrix, matrix_to_rot6d, rot6d_to_matrix

__all__ = ["FINGERS", "KEYPOINT_NAMES", "ShadowHand", "axis_angle_to_matrix", "matrix_to_rot6d", "rot6d_to_matrix"]
