"""The GTSAM set-up on a hand-made case: two keyframes, one plane (the wall z = 3 in the world)."""
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from planesegnet.slam.backend import BackendParams, GraphBackend
from planesegnet.slam.geometry import inverse, plane_to_camera, plane_to_world

# relinearise on every update, so that repeated updates are Gauss-Newton iterations run to convergence (the
# default threshold leaves deltas below 0.01 unapplied, by design of iSAM2)
EXACT = BackendParams(relinearize_threshold=1e-9)
GAUSSIAN = BackendParams(relinearize_threshold=1e-9, plane_huber_k=None)  # OrientedPlane3Factor
PLANE_MODELS = pytest.mark.parametrize("params", [EXACT, GAUSSIAN], ids=["robust-custom", "gaussian"])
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


@PLANE_MODELS
def test_two_poses_one_plane_recovers_truth(params):
    T0, T1 = _poses()
    b = GraphBackend(params)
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


@PLANE_MODELS
def test_plane_factor_corrects_odometry_along_the_normal(params):
    """Odometry says the camera moved 10 cm further towards the wall than it did; two precise plane observations
    (the wall's distance seen from both poses) pull the second pose back along the normal."""
    T0, T1 = _poses()
    wrong = T1.copy()
    wrong[:3, 3] += [0.0, 0.0, 0.10]
    b = GraphBackend(params)
    b.add_keyframe(0, T0, prior="fixed")
    b.add_keyframe(1, wrong)
    b.add_odometry(0, 1, inverse(T0) @ wrong, [0.001] * 3 + [0.2] * 3)  # confident rotation, loose translation
    b.add_plane(0, WALL)
    for k, T in ((0, T0), (1, T1)):
        b.add_plane_observation(k, 0, plane_to_camera(T, WALL), [0.001, 0.001, 0.001])
    for _ in range(10):  # the Huber model starts with the 100-σ residual down-weighted: more steps than Gauss
        b.update()
    # z is observed by the plane to 1 mm against 20 cm of odometry: the error falls by > 99 %; 2 mm bound
    assert abs(b.pose(1)[2, 3] - T1[2, 3]) < 0.002
    # the wall cannot fix x or y: there the (loose) odometry's value stays, within 1 mm
    np.testing.assert_allclose(b.pose(1)[:2, 3], wrong[:2, 3], atol=1e-3)


def test_custom_plane_factor_equals_oriented_plane3_factor():
    """The robust path's CustomFactor has OrientedPlane3Factor's error and Jacobians (compared with a Gaussian
    model on both, where the linearisations must agree to rounding)."""
    import gtsam
    from gtsam.symbol_shorthand import L, X

    from planesegnet.slam.backend import plane3, plane_observation_error

    rng = np.random.default_rng(1)
    noise = gtsam.noiseModel.Diagonal.Sigmas(np.array([0.02, 0.03, 0.01]))
    for _ in range(5):
        T = np.eye(4)
        T[:3, :3] = Rotation.from_rotvec(rng.normal(0, 0.5, 3)).as_matrix()
        T[:3, 3] = rng.normal(0, 1, 3)
        n = rng.normal(size=3)
        world = np.r_[n / np.linalg.norm(n), rng.uniform(-3, 3)]
        m = plane_to_camera(T, world) + np.r_[rng.normal(0, 0.05, 3), rng.normal(0, 0.1)]
        m[:3] /= np.linalg.norm(m[:3])
        values = gtsam.Values()
        values.insert(X(0), gtsam.Pose3(T))
        values.insert(L(0), plane3(world))
        builtin = gtsam.OrientedPlane3Factor(m, noise, X(0), L(0))
        custom = gtsam.CustomFactor(noise, [X(0), L(0)], plane_observation_error(plane3(m)))
        # the same C++ functions evaluated in the same order: equal to double rounding (1e-12 on O(1) values)
        np.testing.assert_allclose(custom.unwhitenedError(values), builtin.unwhitenedError(values), atol=1e-12)
        Ab, Ac = builtin.linearize(values), custom.linearize(values)
        np.testing.assert_allclose(Ac.jacobian()[0], Ab.jacobian()[0], atol=1e-9)
        np.testing.assert_allclose(Ac.jacobian()[1], Ab.jacobian()[1], atol=1e-9)


def _outlier_pull(params) -> float:
    """Keyframe 1 is placed right by odometry (1 cm, 0.01 rad) and sees the wall 30 cm (30 σ) off its true
    distance: how far along the wall's normal does the optimum move it?"""
    T0, T1 = _poses()
    b = GraphBackend(params)
    b.add_keyframe(0, T0, prior="fixed")
    b.add_keyframe(1, T1)
    b.add_odometry(0, 1, inverse(T0) @ T1, [0.01] * 6)
    b.add_plane(0, WALL)
    b.add_plane_observation(0, 0, plane_to_camera(T0, WALL), [0.01, 0.01, 0.01])
    outlier = plane_to_camera(T1, WALL) + np.array([0.0, 0.0, 0.0, 0.30])
    b.add_plane_observation(1, 0, outlier, [0.01, 0.01, 0.01])
    for _ in range(15):
        b.update()
    return abs(float(WALL[:3] @ (b.pose(1)[:3, 3] - T1[:3, 3])))


def test_robust_plane_factor_resists_an_outlier_observation():
    gaussian, robust = _outlier_pull(GAUSSIAN), _outlier_pull(EXACT)
    # Gaussian plane factors: the 30 cm disagreement goes to the pose and the wall, and since the odometry is
    # Huber itself (its pull capped at k σ), the pose takes more than a third of it (> 10 cm, bound 5 cm).
    # Robust plane factors: the outlier's pull is capped at k σ as well, so the pose moves by about k σ (1.3 cm):
    # well under a fifth of the Gaussian case
    assert gaussian > 0.05
    assert robust < 0.2 * gaussian
