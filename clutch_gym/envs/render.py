"""Plots of an episode: speeds with set-points, throwout position, torques."""

from __future__ import annotations

import numpy as np

HISTORY_COLUMNS = ("time", "omega_e", "omega_c", "omega_e_sp", "omega_c_sp", "x_to",
                   "x_to_ref", "T_e", "T_fc")


def episode_figure(history: np.ndarray, title: str = ""):
    """A matplotlib Figure of an episode history (rows of ``HISTORY_COLUMNS``)."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(6.4, 4.8), dpi=100)
    ax_w, ax_x = fig.subplots(2, 1, sharex=True, gridspec_kw={"height_ratios": [3, 2]})
    if len(history):
        t = history[:, 0]
        ax_w.plot(t, history[:, 1], "b-", label="omega_e")
        ax_w.plot(t, history[:, 2], "r-", label="omega_c")
        ax_w.plot(t, history[:, 3], "b--", lw=0.8, label="omega_e set-point")
        ax_w.plot(t, history[:, 4], "r--", lw=0.8, label="omega_c set-point")
        ax_x.plot(t, history[:, 5], "k-", label="x_to")
        ax_x.plot(t, history[:, 6], "k:", lw=0.8, label="x_to_ref")
    ax_w.set_ylabel("speed [rad/s]")
    ax_w.legend(loc="upper left", fontsize=7)
    ax_w.grid(alpha=0.3)
    ax_x.set_ylabel("x_to [mm]")
    ax_x.set_xlabel("time [s]")
    ax_x.legend(loc="lower right", fontsize=7)
    ax_x.grid(alpha=0.3)
    if title:
        ax_w.set_title(title, fontsize=9)
    fig.tight_layout()
    return fig


def figure_to_rgb(fig) -> np.ndarray:
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    canvas = FigureCanvasAgg(fig)
    canvas.draw()
    return np.asarray(canvas.buffer_rgba())[..., :3].copy()


def episode_figure_rgb(history: np.ndarray, state=None) -> np.ndarray:
    """(H, W, 3) uint8 image of :func:`episode_figure`."""
    title = ""
    if state is not None:
        from clutch_gym import plant as P

        title = (f"t = {state[P.TIME]:.2f} s, theta_cm = {state[P.THETA_CM]:.0f} C, "
                 f"theta_cs = {state[P.THETA_CS]:.0f} C, gear {int(state[P.GEAR])}")
    return figure_to_rgb(episode_figure(history, title))
