"""The GTSAM set-up on a hand-made case: two keyframes, one plane (the wall z = 3 in the world)."""
import numpy as np
from scipy.spatial.transform import Rotation

from planesegnet.slam.backend import BackendParams, GraphBackend
from planesegnet.slam.geometry import inverse, plane_to_camera, plane_to_world

# relinearise on every update, so that repeated updates are Gauss-Newton iterations run to convergence (the
# default threshold leaves deltas below 0.01 unapplied, by design of iSAM2)
EXACT = BackendParams(relinearize_threshold=1e-9)
WALL = np.array([0.0, 0.0, -1.0, 3.0])  # n·X + d = 0: the plane z = 3, normal towards the cameras


def _poses():
    T0 = np.eye(4)
    T1 = np.eye(4)
    T1[:3, :3] = Rotation.from_rotvec([0.05, 0.2, -0.1]).as_matrix()
    T1[:3, 3] = [0.4, -0.1, 0.3]
    return T0, T1


def test_plane_transforms_are_inverse_and_match_gtsam():
    import gtsam

    _, T1 = _poses()
    pc = plane_to_camera(T1, WALL)
    np.testing.assert_allclose(plane_to_world(T1, pc), WALL, atol=1e-12)
    g = gtsam.OrientedPlane3(gtsam.Unit3(WALL[:3]), WALL[3]).transform(gtsam.Pose3(T1)).planeCoefficients()
    np.testing.assert_allclose(pc, g, atol=1e-12)


def test_two_poses_one_plane_recovers_truth():
    T0, T1 = _poses()
    b = GraphBackend(EXACT)
    b.add_keyframe(0, T0, prior="fixed")
    start = T1.copy()
    start[:3, 3] += [0.05, -0.03, 0.08]  # wrong initial value: iSAM2 must move it
    b.add_keyframe(1, start)
    b.add_odometry(0, 1, inverse(T0) @ T1, [0.01] * 3 + [0.01] * 3)
    b.add_plane(0, WALL + np.array([0.05, 0.0, 0.0, 0.1]))
    for k, T in ((0, T0), (1, T1)):
        b.add_plane_observation(k, 0, plane_to_camera(T, WALL), [0.01, 0.01, 0.01])
    for _ in range(5):  # exact data: Gauss-Newton converges to the truth
        b.update()
    # consistent, noise-free measurements: the optimum is the truth to solver precision (1e-6 m, well below
    # any sigma used)
    np.testing.assert_allclose(b.pose(1), T1, atol=1e-6)
    plane = b.plane(0)
    np.testing.assert_allclose(plane / np.linalg.norm(plane[:3]), WALL, atol=1e-6)


def test_plane_factor_corrects_odometry_along_the_normal():
    """Odometry says the camera moved 10 cm further towards the wall than it did; two precise plane observations
    (the wall's distance seen from both poses) pull the second pose back along the normal."""
    T0, T1 = _poses()
    wrong = T1.copy()
    wrong[:3, 3] += [0.0, 0.0, 0.10]
    b = GraphBackend(EXACT)
    b.add_keyframe(0, T0, prior="fixed")
    b.add_keyframe(1, wrong)
    b.add_odometry(0, 1, inverse(T0) @ wrong, [0.001] * 3 + [0.2] * 3)  # confident rotation, loose translation
    b.add_plane(0, WALL)
    for k, T in ((0, T0), (1, T1)):
        b.add_plane_observation(k, 0, plane_to_camera(T, WALL), [0.001, 0.001, 0.001])
    for _ in range(5):
        b.update()
    # z is observed by the plane to 1 mm against 20 cm of odometry: the error falls by > 99 %; 2 mm bound
    assert abs(b.pose(1)[2, 3] - T1[2, 3]) < 0.002
    # the wall cannot fix x or y: there the (loose) odometry's value stays, within 1 mm
    np.testing.assert_allclose(b.pose(1)[:2, 3], wrong[:2, 3], atol=1e-3)
