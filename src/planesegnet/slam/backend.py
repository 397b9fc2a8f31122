"""The back end: a GTSAM factor graph solved incrementally by iSAM2.

Variables: ``X(k)`` the Pose3 of keyframe k (camera-to-world, T_world_camera), ``L(j)`` the OrientedPlane3 of map
plane j in the world. Factors: a prior on the first keyframe (and on the first keyframe after a tracking loss,
loose, so the graph stays connected without pretending to know the gap), odometry ``BetweenFactorPose3`` with a
robust Huber model, and plane observations (plane in the keyframe's camera frame).

Planes use GTSAM's convention, the same as ours: n·X + d = 0, and a world plane seen from pose T = (R, t) is
(Rᵀn, d + n·t) in the camera frame. The Python ``OrientedPlane3Factor`` takes only a Gaussian noise model (a
``Robust`` one raises TypeError in gtsam 4.3), so a robust plane observation (the default, ``plane_huber_k``) is
a ``gtsam.CustomFactor`` with the same error and Jacobians (``plane_observation_error``: the landmark moved into
the camera frame by ``OrientedPlane3.transform``, compared with the measurement by ``errorVector``) under a
``noiseModel.Robust`` Huber model; ``plane_huber_k=None`` uses the Gaussian ``OrientedPlane3Factor``. Association
gating (slam/association.py) keeps the grossest outliers out in both cases.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

import gtsam
from gtsam.symbol_shorthand import L, X


@dataclass
class BackendParams:
    prior_sigmas: tuple = (1e-3, 1e-3, 1e-3, 1e-3, 1e-3, 1e-3)   # rad ×3, m ×3 (GTSAM's Pose3 tangent order)
    # the link across a tracking gap: loose against odometry (mm), but a 1 rad / 2 m prior made iSAM2 throw
    # IndeterminateLinearSystem on tum_fr1_rpy (frame 61, after a re-initialisation) where batch LM solved it
    loose_prior_sigmas: tuple = (0.3, 0.3, 0.3, 0.5, 0.5, 0.5)
    huber_k: float = 1.345  # in σ units: Huber's 95 %-efficiency constant
    relinearize_threshold: float = 0.01
    relinearize_skip: int = 1  # relinearise (where needed) on every update
    plane_huber_k: float | None = 1.345  # robust plane observations (σ units); None: Gaussian OrientedPlane3Factor


def pose3(T: np.ndarray) -> gtsam.Pose3:
    return gtsam.Pose3(np.asarray(T, np.float64))


def plane3(plane: np.ndarray) -> gtsam.OrientedPlane3:
    p = np.asarray(plane, np.float64)
    return gtsam.OrientedPlane3(gtsam.Unit3(p[:3]), float(p[3]))


def plane_observation_error(measured: gtsam.OrientedPlane3):
    """The error function of a CustomFactor on (Pose3 T_world_camera, OrientedPlane3 world plane): what
    ``OrientedPlane3Factor::evaluateError`` computes, the world plane transformed into the camera
    (``transform``, with its Jacobians in the pose and the plane) compared with the measured one by
    ``errorVector`` (the normals' Unit3 error on the tangent plane, and d - d_measured), chained."""

    def error(factor, values, jacobians):
        pose = values.atPose3(factor.keys()[0])
        plane = values.atOrientedPlane3(factor.keys()[1])
        H_plane = np.zeros((3, 3), order="F")
        H_pose = np.zeros((3, 6), order="F")
        H_err = np.zeros((3, 3), order="F")
        predicted = plane.transform(pose, H_plane, H_pose)
        err = predicted.errorVector(measured, H_err)
        if jacobians is not None:
            jacobians[0] = H_err @ H_pose
            jacobians[1] = H_err @ H_plane
        return err

    return error


class GraphBackend:
    """Incremental pose/plane graph. Add keyframes, planes and observations, then ``update()``.

    Odometry noise is a (6, 6) covariance or sigmas (σ_rot ×3 rad, σ_trans ×3 m); plane sigmas are (σ ×2 rad on the normal's tangent
    plane, σ_d m)."""

    def __init__(self, params: BackendParams | None = None):
        self.params = params or BackendParams()
        p = gtsam.ISAM2Params()
        p.setRelinearizeThreshold(self.params.relinearize_threshold)
        p.relinearizeSkip = self.params.relinearize_skip
        self.isam = gtsam.ISAM2(p)
        self.graph = gtsam.NonlinearFactorGraph()
        self.values = gtsam.Values()
        self.estimate = gtsam.Values()
        self.n_poses = 0
        self.n_planes = 0
        self.n_plane_factors = 0

    # ------------------------------------------------------------------ building
    def add_keyframe(self, k: int, initial_pose: np.ndarray, *, prior: str | None = None) -> None:
        """A new Pose3 X(k) with initial value ``initial_pose`` (4×4); ``prior`` "fixed" (the first keyframe,
        the gauge) or "loose" (re-initialised after a tracking loss), or None."""
        self.values.insert(X(k), pose3(initial_pose))
        self.n_poses += 1
        if prior is not None:
            sig = self.params.prior_sigmas if prior == "fixed" else self.params.loose_prior_sigmas
            self.graph.add(gtsam.PriorFactorPose3(X(k), pose3(initial_pose),
                                                  gtsam.noiseModel.Diagonal.Sigmas(np.asarray(sig, float))))

    def add_odometry(self, k_from: int, k_to: int, T_from_to: np.ndarray, covariance) -> None:
        """Relative pose T_from_to = T_world_from⁻¹ · T_world_to, measured by tracking, with its (6, 6)
        covariance of (ω, τ) (GTSAM's tangent order, right perturbation), or (6,) sigmas."""
        c = np.asarray(covariance, float)
        base = gtsam.noiseModel.Gaussian.Covariance(c) if c.ndim == 2 else gtsam.noiseModel.Diagonal.Sigmas(c)
        noise = gtsam.noiseModel.Robust.Create(gtsam.noiseModel.mEstimator.Huber.Create(self.params.huber_k), base)
        self.graph.add(gtsam.BetweenFactorPose3(X(k_from), X(k_to), pose3(T_from_to), noise))

    def add_plane(self, j: int, plane_world: np.ndarray) -> None:
        """A new OrientedPlane3 L(j) with initial value [nx, ny, nz, d] (world)."""
        self.values.insert(L(j), plane3(plane_world))
        self.n_planes += 1

    def add_plane_observation(self, k: int, j: int, plane_camera: np.ndarray, sigmas) -> None:
        """Plane j observed from keyframe k as [nx, ny, nz, d] in the camera frame, oriented like the landmark."""
        noise = gtsam.noiseModel.Diagonal.Sigmas(np.asarray(sigmas, float))
        if self.params.plane_huber_k is None:
            self.graph.add(gtsam.OrientedPlane3Factor(np.asarray(plane_camera, np.float64), noise, X(k), L(j)))
        else:
            robust = gtsam.noiseModel.Robust.Create(
                gtsam.noiseModel.mEstimator.Huber.Create(self.params.plane_huber_k), noise)
            self.graph.add(gtsam.CustomFactor(robust, [X(k), L(j)], plane_observation_error(plane3(plane_camera))))
        self.n_plane_factors += 1

    def add_plane_equality(self, j_keep: int, j_gone: int, sigmas=(1e-3, 1e-3, 1e-3)) -> None:
        """Map planes j_keep and j_gone found to be one surface (slam/map.py, ``coplanar_adjacent``): a factor
        on (L(j_keep), L(j_gone)) whose error is ``errorVector`` between the two (normal on the tangent plane,
        offset), tight, so both variables become one plane and the observations of either constrain both."""
        def error(factor, values, jacobians):
            a = values.atOrientedPlane3(factor.keys()[0])
            b = values.atOrientedPlane3(factor.keys()[1])
            H_a = np.zeros((3, 3), order="F")
            H_b = np.zeros((3, 3), order="F")
            err = a.errorVector(b, H_a, H_b)
            if jacobians is not None:
                jacobians[0] = H_a
                jacobians[1] = H_b
            return err

        noise = gtsam.noiseModel.Diagonal.Sigmas(np.asarray(sigmas, float))
        self.graph.add(gtsam.CustomFactor(noise, [L(j_keep), L(j_gone)], error))

    # ------------------------------------------------------------------ solving
    def update(self) -> None:
        """Hand the new factors and variables to iSAM2 and refresh the estimate."""
        self.isam.update(self.graph, self.values)
        self.graph = gtsam.NonlinearFactorGraph()
        self.values = gtsam.Values()
        self.estimate = self.isam.calculateEstimate()

    def pose(self, k: int) -> np.ndarray:
        """(4, 4) current estimate of keyframe k (the initial value until the next update)."""
        if self.estimate.exists(X(k)):
            return self.estimate.atPose3(X(k)).matrix()
        return self.values.atPose3(X(k)).matrix()

    def plane(self, j: int) -> np.ndarray:
        """(4,) current estimate [nx, ny, nz, d] of map plane j (world)."""
        v = self.estimate if self.estimate.exists(L(j)) else self.values
        return np.asarray(v.atOrientedPlane3(L(j)).planeCoefficients(), np.float64)
