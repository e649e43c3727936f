"""Plots of an episode: speeds with dashed set-points, throwout-bearing position.

One set of plotting functions for the demo and the paper figures, and the env's
``rgb_array`` frames (:class:`EpisodeRenderer`: the same figure with fixed axis limits, drawn
incrementally); trajectories are rows of ``clutch_gym.envs.core.TRAJECTORY_COLUMNS``.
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
    """(H, W, 3) uint8 image of :func:`episode_figure`, plotted from scratch (the env renders
    with :class:`EpisodeRenderer` instead: the same figure, drawn incrementally)."""
    title = render_title(state) if state is not None else ""
    return figure_to_rgb(episode_figure(traj, title))


# ---- the env's incremental renderer ------------------------------------------------------
#: (column, format, line width, label) of the speed and throwout plots, in plotting order;
#: the same styles as :func:`plot_speeds` and :func:`plot_throwout`.
_SPEED_LINES = (("omega_e", "b-", 1.2, "omega_e"), ("omega_c", "r-", 1.2, "omega_c"),
                ("omega_e_sp", "b--", 0.8, "omega_e set-point"),
                ("omega_c_sp", "r--", 0.8, "omega_c set-point"))
_THROWOUT_LINES = (("x_to", "k-", 1.2, "x_to"), ("x_to_ref", "g:", 0.8, "x_to_ref"))
#: headroom of the fixed axis limits, as a fraction of their span
_HEADROOM = 0.05


def render_title(state) -> str:
    """The frame's title: time, temperatures and gear of plant state ``state``."""
    from clutch_gym import plant as P

    return (f"t = {state[P.TIME]:.2f} s, theta_cm = {state[P.THETA_CM]:.0f} C, "
            f"theta_cs = {state[P.THETA_CS]:.0f} C, gear {int(state[P.GEAR])}")


def nominal_limits(core) -> dict:
    """Fixed axis limits of an episode of ``core`` (an :class:`~clutch_gym.envs.core.EnvCore`),
    from its parameters and observation bounds, never from the data:

    * time: [0, episode length] (``max_episode_steps``, else the registration's TimeLimit);
    * speeds: [0, the highest of idle, launch lock-up and upshift start speeds and the
      set-points' upper observation bounds where those stay below the engine's runaway
      speed], with ``_HEADROOM``;
    * throwout position: the x_to / x_to_ref observation bounds (stroke and TCU kiss point).

    A trace that leaves them widens the axis once (see :class:`EpisodeRenderer`)."""
    from clutch_gym.envs.core import OBS_NAMES, registered_horizon_steps

    p, sc = core.params, core.params.scenario
    steps = core.max_episode_steps if core.max_episode_steps > 0 else registered_horizon_steps(
        core.manoeuvre)
    lo = dict(zip(OBS_NAMES, (float(v) for v in core.obs_low), strict=False))
    hi = dict(zip(OBS_NAMES, (float(v) for v in core.obs_high), strict=False))
    runaway = hi["omega_e_rad_s"]
    top = max(p.engine.idle_speed_rad_s, sc.launch_lock_speed_rad_s,
              sc.upshift_start_speed_rad_s,
              *(hi[k] for k in ("omega_e_sp_rad_s", "omega_c_sp_rad_s") if hi[k] < runaway))
    x_lo = min(lo["x_to_mm"], lo["x_to_ref_mm"])
    x_hi = max(hi["x_to_mm"], hi["x_to_ref_mm"])
    return {"time": _pad(0.0, steps * sc.control_period_s),
            "speed": _pad(0.0, top), "x_to": _pad(x_lo, x_hi)}


def _pad(lo: float, hi: float) -> tuple[float, float]:
    span = (hi - lo) or 1.0
    return lo - _HEADROOM * span, hi + _HEADROOM * span


class EpisodeRenderer:
    """The env's ``rgb_array`` frames, drawn incrementally (issue 12: about 4 frames/s when
    every frame built and plotted a new figure of the whole episode).

    The same figure as :func:`episode_figure_rgb` (speeds with dashed set-points above,
    throwout position and reference below, the state in the title), built once with fixed
    axis limits (:func:`nominal_limits`). Its static part (axes, ticks, grid, labels) is drawn
    once and kept as a pixel background; a frame restores it, appends the rows recorded since
    the last frame to preallocated arrays, points the lines at them (``Line2D.set_data``) and
    draws only the lines, spines, legends and title on top, in the order a full draw uses. A
    trace leaving the fixed limits widens that axis and redraws the background once. A new
    history list (the env's reset) clears the traces.
    """

    def __init__(self, core, figsize=(6.4, 4.8), dpi: int = 100):
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure

        self._limits = nominal_limits(core)
        self.fig = Figure(figsize=figsize, dpi=dpi)
        self.canvas = FigureCanvasAgg(self.fig)
        self.ax_w, self.ax_x = self.fig.subplots(2, 1, sharex=True,
                                                 gridspec_kw={"height_ratios": [3, 2]})
        self.lines = {}
        for ax, specs in ((self.ax_w, _SPEED_LINES), (self.ax_x, _THROWOUT_LINES)):
            for col, fmt, lw, label in specs:
                (self.lines[col],) = ax.plot([], [], fmt, lw=lw, label=label)
        self.ax_w.set_ylabel("angular speed [rad/s]")
        self.ax_x.set_ylabel("x_to [mm]")
        self.ax_x.set_xlabel("time [s]")
        for ax, loc in ((self.ax_w, "upper left"), (self.ax_x, "lower right")):
            ax.grid(alpha=0.3)
            ax.legend(fontsize=7, loc=loc)
        # a title of the usual length while laying out, so tight_layout leaves room for it;
        # placed explicitly (y = 1: where the automatic placement puts it without top ticks),
        # the automatic placement moves it when it is hidden for the background
        self.ax_w.set_title("t = 10.00 s, theta_cm = 350 C, theta_cs = 250 C, gear 2",
                            fontsize=9, y=1.0)
        self._apply_limits(self._limits)
        self.fig.tight_layout()
        # what a frame draws over the background, per axes in a full draw's zorder
        self._dynamic = []
        for ax in (self.ax_w, self.ax_x):
            artists = [*(ln for ln in ax.get_lines()), *ax.spines.values(), ax.title,
                       ax.get_legend()]
            self._dynamic.append((ax, sorted(artists, key=lambda a: a.get_zorder())))
        cols = [c for c, *_ in (*_SPEED_LINES, *_THROWOUT_LINES)]
        self._col_index = [_COL["time"], *(_COL[c] for c in cols)]
        self._cols = cols
        self._data = np.zeros((0, len(self._col_index)))
        self._n = 0
        self._source = None
        self._background = None
        self._current = dict(self._limits)
        self.background_draws = 0        # full draws of the figure (tests, benchmarks)

    # -- data ------------------------------------------------------------------------------
    def clear(self) -> None:
        """Forget the traces (a new episode); the limits go back to the nominal ones."""
        self._n = 0
        self._source = None
        if self._current != self._limits:
            self._current = dict(self._limits)
            self._apply_limits(self._current)
            self._background = None

    def _append(self, rows) -> None:
        k = len(rows)
        if k == 0:
            return
        need = self._n + k
        if need > len(self._data):
            grown = np.zeros((max(need, 2 * len(self._data), 1024), self._data.shape[1]))
            grown[:self._n] = self._data[:self._n]
            self._data = grown
        new = np.asarray(rows, dtype=np.float64)[:, self._col_index]
        self._data[self._n:need] = new
        self._n = need
        self._widen(new)

    def _widen(self, new: np.ndarray) -> None:
        """Widen an axis (and redraw the background) where the new rows leave it."""
        t, w, x = new[:, 0], new[:, 1:5], new[:, 5:7]
        changed = False
        for key, values in (("time", t), ("speed", w), ("x_to", x)):
            finite = values[np.isfinite(values)]
            if finite.size == 0:
                continue
            lo, hi = self._current[key]
            v_lo, v_hi = float(finite.min()), float(finite.max())
            if v_lo < lo or v_hi > hi:
                span = max(hi, v_hi) - min(lo, v_lo)
                # grow by a quarter of the span beyond the data, so a drifting trace redraws rarely
                self._current[key] = (min(lo, v_lo - 0.25 * span if v_lo < lo else lo),
                                      max(hi, v_hi + 0.25 * span if v_hi > hi else hi))
                changed = True
        if changed:
            self._apply_limits(self._current)
            self._background = None

    def _apply_limits(self, limits: dict) -> None:
        self.ax_x.set_xlim(*limits["time"])          # shared with the speed axes
        self.ax_w.set_ylim(*limits["speed"])
        self.ax_x.set_ylim(*limits["x_to"])

    # -- drawing ---------------------------------------------------------------------------
    def _draw_background(self) -> None:
        hidden = [a for _, artists in self._dynamic for a in artists]
        for a in hidden:
            a.set_visible(False)
        self.canvas.draw()
        self.background_draws += 1
        self._background = self.canvas.copy_from_bbox(self.fig.bbox)
        for a in hidden:
            a.set_visible(True)

    def render(self, history, state=None) -> np.ndarray:
        """(H, W, 3) uint8 frame of ``history`` (a list of ``TRAJECTORY_COLUMNS`` rows the
        env appends to; only the rows added since the last call are read) and ``state``
        (the plant state the title describes)."""
        if history is not self._source or len(history) < self._n:
            self.clear()
            self._source = history
        self._append(history[self._n:])
        if self._background is None:
            self._draw_background()
        n, d = self._n, self._data
        for k, col in enumerate(self._cols):
            self.lines[col].set_data(d[:n, 0], d[:n, k + 1])
        self.ax_w.title.set_text(render_title(state) if state is not None else "")
        self.canvas.restore_region(self._background)
        for ax, artists in self._dynamic:
            for a in artists:
                ax.draw_artist(a)
        return np.asarray(self.canvas.buffer_rgba())[..., :3].copy()

    def full_frame(self) -> np.ndarray:
        """The current figure drawn from scratch (a reference for the incremental frames)."""
        self.canvas.draw()
        self._background = None       # the canvas now holds a full draw, not a frame
        return np.asarray(self.canvas.buffer_rgba())[..., :3].copy()
