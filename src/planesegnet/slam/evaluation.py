"""Trajectory metrics and pictures with **evo** (Grupp, github.com/MichaelGrupp/evo): ATE RMSE after an SE(3)
Umeyama alignment (no scale: RGB-D has metric depth) and RPE RMSE of the translation between consecutive
matched poses, as TUM's tools report them."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from ..errors import InputError


def trajectory(timestamps, poses):
    from evo.core.trajectory import PoseTrajectory3D

    return PoseTrajectory3D(poses_se3=[np.asarray(p, np.float64) for p in poses],
                            timestamps=np.asarray(timestamps, np.float64))


def read_tum(path) -> tuple[np.ndarray, list]:
    """A TUM trajectory file -> (timestamps, 4×4 poses). One-line InputError naming the file when unreadable."""
    from evo.tools import file_interface

    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: no such ground-truth file")
    try:
        traj = file_interface.read_tum_trajectory_file(str(path))
    except Exception as e:  # evo raises its own FileInterfaceException and ValueErrors
        raise InputError(f"{path}: not a TUM trajectory ('timestamp tx ty tz qx qy qz qw' per line): {e}") from None
    return np.asarray(traj.timestamps), list(traj.poses_se3)


def evaluate(est_times, est_poses, gt_times, gt_poses, *, max_time_difference_s: float = 0.02):
    """-> (metrics dict, aligned estimate, reference), the trajectories synchronised by timestamp."""
    from evo.core import metrics, sync

    ref, est = sync.associate_trajectories(trajectory(gt_times, gt_poses), trajectory(est_times, est_poses),
                                           max_diff=max_time_difference_s)
    if ref.num_poses < 3:
        raise InputError(f"only {ref.num_poses} estimated poses have a ground-truth pose within "
                         f"{max_time_difference_s} s: check the timestamps")
    est.align(ref, correct_scale=False)
    ape = metrics.APE(metrics.PoseRelation.translation_part)
    ape.process_data((ref, est))
    rpe = metrics.RPE(metrics.PoseRelation.translation_part, delta=1, delta_unit=metrics.Unit.frames,
                      all_pairs=False)
    rpe.process_data((ref, est))
    rpe_rot = metrics.RPE(metrics.PoseRelation.rotation_angle_deg, delta=1, delta_unit=metrics.Unit.frames,
                          all_pairs=False)
    rpe_rot.process_data((ref, est))
    rmse = metrics.StatisticsType.rmse
    return {"ate_rmse_m": float(ape.get_statistic(rmse)), "rpe_rmse_m": float(rpe.get_statistic(rmse)),
            "rpe_rmse_deg": float(rpe_rot.get_statistic(rmse)), "frames_evaluated": int(ref.num_poses)}, est, ref


def plot_trajectories(path, est, ref, title: str = "") -> None:
    """Top-down (x-y: the ground truth's frame, z up on the real sequences) plot of the aligned estimate against
    the ground truth, with evo's plotting."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from evo.tools import plot

    fig = plt.figure(figsize=(6, 5))
    ax = plot.prepare_axis(fig, plot.PlotMode.xy)
    plot.traj(ax, plot.PlotMode.xy, ref, style="--", color="grey", label="ground truth")
    plot.traj(ax, plot.PlotMode.xy, est, style="-", color="tab:blue", label="estimate")
    ax.legend()
    ax.set_title(title)
    _save(fig, path)


def plot_map(path, points, colours, poses, title: str = "") -> None:
    """Top-down picture of the map points (coloured by plane) with the camera path. The map's frame is the first
    camera's (x right, y down, z forward), so "from above" is the x-z plane, looking along +y."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5, 5))
    if len(points):
        order = np.argsort(-points[:, 1])  # higher points (smaller y) drawn last, as seen from above
        ax.scatter(points[order, 0], points[order, 2], c=colours[order] / 255.0, s=1, linewidths=0)
    if len(poses):
        xz = np.array([p[:3, 3] for p in poses])
        ax.plot(xz[:, 0], xz[:, 2], "k-", lw=1, label="camera")
        ax.legend()
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("z (m)")
    ax.set_title(title)
    _save(fig, path)


def _save(fig, path) -> None:
    import matplotlib.pyplot as plt

    from ..utils.io import atomic_path

    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=110, bbox_inches="tight", format="png")
    plt.close(fig)
