"""Top-down trajectory plot: ground truth vs aligned estimate, coloured by ATE."""
from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use('Agg')
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from .trajectory_metrics import TrajectoryReport  # noqa: E402


def plot_trajectory_top_down(report: TrajectoryReport, out: str | Path, title: str = '') -> Path:
    """Projects on the plane of the two largest GT extents (floor plane for a level camera)."""
    gt, est = report.gt_positions, report.est_aligned
    axes = np.argsort(np.ptp(gt, axis=0))[::-1][:2]
    fig, ax = plt.subplots(figsize=(6, 5), dpi=110)
    ax.plot(gt[:, axes[0]], gt[:, axes[1]], 'k--', lw=1, label='ground truth')
    sc = ax.scatter(est[:, axes[0]], est[:, axes[1]], c=report.errors * 100, s=6, cmap='viridis',
                    label='estimate (aligned)')
    fig.colorbar(sc, ax=ax, label='ATE (cm)')
    ax.set_aspect('equal')
    ax.set_xlabel('xyz'[axes[0]] + ' (m)')
    ax.set_ylabel('xyz'[axes[1]] + ' (m)')
    ax.set_title(title or f'ATE RMSE {report.ate_rmse_m * 100:.2f} cm')
    ax.legend(loc='best', fontsize=8)
    fig.tight_layout()
    fig.savefig(out)
    plt.close(fig)
    return Path(out)
