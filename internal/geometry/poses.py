"""Camera poses in numpy: look-at poses, projection matrices P = K [R | t] built and decomposed
(OpenCV world-to-camera, looking along +z), the release's average pose, padding to [N, 4, 4] and
similarity transforms. Camera axes are OpenGL's (internal/geometry/camera.py states the
conventions)."""
import numpy as np

from internal.geometry import camera


def look_at(eye, target, up=(0.0, 0.0, 1.0)):
  """Camera-to-world matrix [4, 4] of a camera at `eye` [3] looking at `target` [3].

  OpenGL axes: the camera's -z points at the target, +x is right and +y is as close to `up` as the
  view direction allows. Raises ValueError when the view direction is parallel to `up`.
  """
  eye = np.asarray(eye, dtype=np.float64)
  forward = np.asarray(target, dtype=np.float64) - eye
  forward /= np.linalg.norm(forward)
  right = np.cross(forward, np.asarray(up, dtype=np.float64))
  norm = np.linalg.norm(right)
  if norm < 1e-9:
    raise ValueError(f'look_at: view direction {forward} is parallel to up {up}; pick another up')
  right /= norm
  true_up = np.cross(right, forward)
  c2w = np.eye(4)
  c2w[:3, 0], c2w[:3, 1], c2w[:3, 2], c2w[:3, 3] = right, true_up, -forward, eye
  return c2w

# Projection matrices P = K [R | t] (OpenCV: world-to-camera x_cam = R x + t, looking along +z).
_OPENCV_FROM_OPENGL = np.diag([1.0, -1.0, -1.0, 1.0])

def rq_decomposition(m):
  """m [3, 3] = upper @ orthogonal with `upper` upper-triangular with a positive diagonal.

  Numpy's QR of the row-reversed transpose: with the exchange matrix E (E = E^T = E^-1),
  (E m)^T = q r gives m = (E r^T E) (E q^T), an upper-triangular times an orthogonal matrix; then
  the signs of the diagonal are moved from the first factor into the second.
  """
  m = np.asarray(m, dtype=np.float64)
  exchange = np.eye(3)[::-1]
  q, r = np.linalg.qr((exchange @ m).T)
  upper, orthogonal = exchange @ r.T @ exchange, exchange @ q.T
  signs = np.where(np.diag(upper) < 0.0, -1.0, 1.0)
  return upper * signs, signs[:, None] * orthogonal

def decompose_projection(projection):
  """K [3, 3] (K[2, 2] = 1, positive diagonal), R [3, 3] (det +1) and t [3] of P ~ K [R | t].

  P is known up to a non-zero scale, of either sign: when the RQ factor R has det -1 the camera is
  -P = K [-R | -t]. Raises ValueError for a singular left 3x3 block.
  """
  p = np.asarray(projection, dtype=np.float64)
  if p.shape != (3, 4):
    raise ValueError(f'a projection matrix is [3, 4], got shape {p.shape}')
  if abs(np.linalg.det(p[:, :3])) < 1e-12 * np.abs(p[:, :3]).max()**3:
    raise ValueError('the left 3x3 block of the projection matrix is singular')
  k, rotation = rq_decomposition(p[:, :3])
  column = p[:, 3]
  if np.linalg.det(rotation) < 0.0:
    rotation, column = -rotation, -column
  t = np.linalg.solve(k, column)
  return k / k[2, 2], rotation, t

def c2w_from_extrinsics(rotation, t):
  """OpenGL camera-to-world [4, 4] of an OpenCV world-to-camera x_cam = R x + t."""
  c2w = np.eye(4)
  c2w[:3, :3], c2w[:3, 3] = np.asarray(rotation).T, -np.asarray(rotation).T @ np.asarray(t)
  return c2w @ _OPENCV_FROM_OPENGL

def projection_matrix(intrinsics, c2w):
  """P = K [R | t] [3, 4] of K [3, 3] and an OpenGL camera-to-world [3, 4] or [4, 4]."""
  rotation, position = camera.split_pose(c2w)
  world_to_camera = (rotation @ _OPENCV_FROM_OPENGL[:3, :3]).T
  extrinsics = np.concatenate([world_to_camera, -world_to_camera @ position[:, None]], axis=1)
  return np.asarray(intrinsics, dtype=np.float64) @ extrinsics

def average_pose(c2w):
  """Camera-to-world [4, 4] at the mean position of poses [N, 3 or 4, 4], with the mean backward
  (z) axis and right = unit(mean up x backward), up = backward x right (the release's re-centring
  pose: applying its inverse puts the mean camera at the origin looking along -z)."""
  c2w = np.asarray(c2w, dtype=np.float64)
  backward = c2w[:, :3, 2].mean(axis=0)
  backward /= np.linalg.norm(backward)
  right = np.cross(c2w[:, :3, 1].mean(axis=0), backward)
  right /= np.linalg.norm(right)
  pose = np.eye(4)
  pose[:3, 0], pose[:3, 1], pose[:3, 2] = right, np.cross(backward, right), backward
  pose[:3, 3] = c2w[:, :3, 3].mean(axis=0)
  return pose

def pad_poses(c2w):
  """[N, 4, 4] float64 of camera-to-world matrices [N, 3, 4] or [N, 4, 4]."""
  c2w = np.asarray(c2w, dtype=np.float64)
  if c2w.shape[1] == 4:
    return c2w
  bottom = np.broadcast_to([0.0, 0.0, 0.0, 1.0], (len(c2w), 1, 4))
  return np.concatenate([c2w, bottom], axis=1)

def transform_poses(transform, c2w):
  """Poses [N, 4, 4] moved by a similarity `transform` [4, 4] (s R | t): positions x -> s R x + t,
  rotations R_c -> R R_c (kept orthonormal)."""
  transform = np.asarray(transform, dtype=np.float64)
  c2w = pad_poses(c2w)
  linear = transform[:3, :3]
  scale = np.cbrt(np.linalg.det(linear))
  out = np.array(c2w)
  out[:, :3, :3] = (linear / scale) @ c2w[:, :3, :3]
  out[:, :3, 3] = c2w[:, :3, 3] @ linear.T + transform[:3, 3]
  return out
