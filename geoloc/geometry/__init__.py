"""geoloc.geometry: the pose algebra every other layer computes through.

Conventions (stated once here; docs/conventions.md has the long form):

- A pose is a pypose ``SE3`` LieTensor ``[tx, ty, tz, qx, qy, qz, qw]``: camera-to-world
  (the camera's placement in the world), metres. Camera frame x right, y down, z forward.
- Quaternions are ``[x, y, z, w]`` inside geoloc and in TUM files; kornia and Cambridge
  Landmarks are ``[w, x, y, z]``; convert at the boundary with ``order="wxyz"``.
- ``log q = (v / |v|) arccos(w)`` for unit ``q = (v, w)`` on the hemisphere ``w >= 0``:
  half the rotation vector. The 6-vector ``[t, log q]`` is what networks regress.
- Relative pose from frame ``i`` to ``j``: ``T_ij = P_i^-1 P_j`` (in camera ``i``'s frame),
  so ``P_j = P_i T_ij``; it does not depend on the world frame.
- Errors: translation ``|t_pred - t_gt|`` metres, rotation ``2 arccos |<q_pred, q_gt>|`` degrees.
- ``D(P_hat, P) = |t_hat - t|_1 e^-beta + beta + |w_hat - w|_1 e^-gamma + gamma`` (eq. 7).

Every function is written in plain torch on the LieTensor's storage, so autograd gives
ordinary derivatives, on any device and in float32 or float64.

Which function to use:

- read a 4x4 pose file, write one: :func:`matrix_to_pose`, :func:`pose_to_matrix`
- TUM / Cambridge lines: :func:`pose_from_translation_quaternion`, :func:`pose_to_translation_quaternion`
- a rotation matrix and a translation (INS, NVM): :func:`pose_from_rotation_translation`
- world-to-camera ``(q_wxyz, t)`` (COLMAP, hloc): :func:`pose_from_world_to_camera`,
  :func:`pose_to_world_to_camera`; an OpenGL camera (nerfstudio, ARKit): :func:`opengl_to_opencv`;
  a gravity-aligned world: :func:`gravity_alignment`, :func:`mean_camera_up`
- RobotCar roll/pitch/yaw (``Rz Ry Rx``): :func:`pose_from_xyz_rpy`, :func:`euler_to_matrix`
- poses at query times (linear translation, slerp rotation): :func:`interpolate_poses`
- network output to pose and back: :func:`logq_to_pose`, :func:`pose_to_logq`
- the motion between two frames: :func:`relative_pose`; along a clip: :func:`consecutive_relative_poses`
- chain a global pose with VO (``P_i T_{i,i+1}``): :func:`compose`; :func:`invert`
- the pinhole camera (pixels and depth to points, points to pixels, OpenCV's ``rvec, tvec``):
  :func:`backproject_pixels`, :func:`project_points`, :func:`world_to_camera_points`,
  :func:`viewing_directions`, :func:`direction_angles_deg`,
  :func:`pose_to_rvec_tvec`, :func:`pose_from_rvec_tvec`
- move points: :func:`transform_points`; rescale translations (normalization): :func:`affine_translation`
- benchmark errors: :func:`pose_errors`, then :func:`error_summary`
- the paper's loss term ``D``: :class:`PoseDistance`; per sample: :func:`heteroscedastic_distance`
- test-time pose graph optimization (paper eq. (4)): :class:`PoseGraph`; SE(3) exp/log and
  Jacobians: :mod:`geoloc.geometry.lie`
- a frame seen from a displaced camera, with its depth (novel views): :func:`warp_to_offset`;
  the displacements: :func:`random_offsets`; a clip's poses after one: :func:`displace_clip`
- raw quaternion algebra (rarely needed above this layer): :mod:`geoloc.geometry.quaternion`
"""

from geoloc.geometry.camera import (
    backproject_pixels,
    direction_angles_deg,
    pose_from_rvec_tvec,
    pose_to_rvec_tvec,
    project_points,
    viewing_directions,
    world_to_camera_points,
)
from geoloc.geometry.composition import (
    affine_translation,
    compose,
    consecutive_relative_poses,
    invert,
    relative_pose,
    transform_points,
)
from geoloc.geometry.conversions import (
    ORTHONORMAL_ATOL,
    ORTHONORMALIZE_MAX,
    identity_pose,
    matrix_to_pose,
    pose_from_rotation_translation,
    pose_from_translation_quaternion,
    pose_to_matrix,
    pose_to_translation_quaternion,
)
from geoloc.geometry.distance import PoseDistance, heteroscedastic_distance
from geoloc.geometry.errors import error_summary, pose_errors, rotation_angle_deg
from geoloc.geometry.euler import euler_to_matrix, pose_from_xyz_rpy
from geoloc.geometry.frames import (
    UNIT_QUATERNION_ATOL,
    gravity_alignment,
    mean_camera_up,
    opengl_to_opencv,
    pose_from_world_to_camera,
    pose_to_world_to_camera,
)
from geoloc.geometry.interpolation import interpolate_poses
from geoloc.geometry.logq import logq_to_pose, pose_to_logq
from geoloc.geometry.posegraph import ConvergenceWarning, PoseGraph, PoseGraphResult
from geoloc.geometry.warp import WarpedView, displace_clip, random_offsets, warp_to_offset

__all__ = [
    "ORTHONORMALIZE_MAX",
    "ORTHONORMAL_ATOL",
    "UNIT_QUATERNION_ATOL",
    "ConvergenceWarning",
    "PoseDistance",
    "PoseGraph",
    "PoseGraphResult",
    "WarpedView",
    "affine_translation",
    "backproject_pixels",
    "compose",
    "consecutive_relative_poses",
    "direction_angles_deg",
    "displace_clip",
    "error_summary",
    "euler_to_matrix",
    "gravity_alignment",
    "heteroscedastic_distance",
    "identity_pose",
    "interpolate_poses",
    "invert",
    "logq_to_pose",
    "matrix_to_pose",
    "mean_camera_up",
    "opengl_to_opencv",
    "pose_errors",
    "pose_from_rotation_translation",
    "pose_from_rvec_tvec",
    "pose_from_translation_quaternion",
    "pose_from_world_to_camera",
    "pose_from_xyz_rpy",
    "pose_to_logq",
    "pose_to_matrix",
    "pose_to_rvec_tvec",
    "pose_to_translation_quaternion",
    "pose_to_world_to_camera",
    "project_points",
    "random_offsets",
    "relative_pose",
    "rotation_angle_deg",
    "transform_points",
    "viewing_directions",
    "warp_to_offset",
    "world_to_camera_points",
]
