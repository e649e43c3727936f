"""Plots of an episode: speeds with dashed set-points, throwout-bearing position.

One set of plotting functions for the env's ``rgb_array`` render, the demo and the paper
figures; trajectories are rows of ``clutch_gym.envs.core.TRAJECTORY_COLUMNS``.
"""

from __future__ import annotations

import numpy as np

from clutch_gym.envs.core import TRAJECTORY_COLUMNS

_COL = {name: k for k, name in enumerate(TRAJECTORY_COLUMNS)}


def plot_speeds(ax, traj: np.ndarray, title: str = "", legend_size: int = 7) -> None:
    """Engine (blue) and clutch (red) speeds, set-points dashed (the paper's Figs. 6/8/11)."""
    if len(traj):
        t = traj[:, _COL["time"]]
        ax.plot(t, traj[:, _COL["omega_e"]], "b-", lw=1.2, label="omega_e")
        ax.plot(t, traj[:, _COL["omega_c"]], "r-", lw=1.2, label="omega_c")
        ax.plot(t, traj[:, _COL["omega_e_sp"]], "b--", lw=0.8, label="omega_e set-point")
        ax.plot(t, traj[:, _COL["omega_c_sp"]], "r--", lw=0.8, label="omega_c set-point")
    ax.set_ylabel("angular speed [rad/s]")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=legend_size, loc="upper left")
    if title:
        ax.set_title(title, fontsize=9)


def plot_throwout(ax, traj: np.ndarray, title: str = "", legend_size: int = 7) -> None:
    """Throwout-bearing position and its reference (the paper's Figs. 7/9)."""
    if len(traj):
        t = traj[:, _COL["time"]]
        ax.plot(t, traj[:, _COL["x_to"]], "k-", lw=1.2, label="x_to")
        ax.plot(t, traj[:, _COL["x_to_ref"]], "g:", lw=0.8, label="x_to_ref")
    ax.set_ylabel("x_to [mm]")
    ax.set_xlabel("time [s]")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=legend_size, loc="lower right")
    if title:
        ax.set_title(title, fontsize=9)


def episode_figure(traj: np.ndarray, title: str = ""):
    """A matplotlib Figure: speeds above, throwout position below."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(6.4, 4.8), dpi=100)
    ax_w, ax_x = fig.subplots(2, 1, sharex=True, gridspec_kw={"height_ratios": [3, 2]})
    plot_speeds(ax_w, traj, title)
    plot_throwout(ax_x, traj)
    fig.tight_layout()
    return fig


def figure_to_rgb(fig) -> np.ndarray:
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    canvas = FigureCanvasAgg(fig)
    canvas.draw()
    return np.asarray(canvas.buffer_rgba())[..., :3].copy()


def episode_figure_rgb(traj: np.ndarray, state=None) -> np.ndarray:
    """(H, W, 3) uint8 image of :func:`episode_figure`."""
    title = ""
    if state is not None:
        from clutch_gym import plant as P

        title = (f"t = {state[P.TIME]:.2f} s, theta_cm = {state[P.THETA_CM]:.0f} C, "
                 f"theta_cs = {state[P.THETA_CS]:.0f} C, gear {int(state[P.GEAR])}")
    return figure_to_rgb(episode_figure(traj, title))
