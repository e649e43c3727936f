"""The env's rgb_array render (issue 12): incremental, same content as a full draw."""

from __future__ import annotations

from unittest import mock

import gymnasium
import numpy as np
import pytest
from matplotlib.axes import Axes
from matplotlib.figure import Figure

import clutch_gym  # noqa: F401
from clutch_gym.envs.render import EpisodeRenderer, nominal_limits

ACTION = np.float32([0.3, 0.2])


def _env(env_id="ClutchGym/Launch-v0"):
    env = gymnasium.make(env_id, render_mode="rgb_array", temperatures="144_110")
    env.reset(seed=0)
    return env


def _trace_lengths(env):
    return {ln.get_label(): len(ln.get_xdata())
            for ax in (env.unwrapped._renderer.ax_w, env.unwrapped._renderer.ax_x)
            for ln in ax.get_lines()}


def test_frames_have_shape_dtype_and_change():
    env = _env()
    first = env.render()
    assert isinstance(first, np.ndarray) and first.dtype == np.uint8
    assert first.shape == (480, 640, 3)
    frames = [first]
    for _ in range(40):
        env.step(ACTION)
        frames.append(env.render())
    assert all(f.shape == first.shape and f.dtype == np.uint8 for f in frames)
    assert first.min() != first.max()
    # every frame differs from the previous one (the traces grow, the title's time moves)
    assert all(np.any(a != b) for a, b in zip(frames[:-1], frames[1:], strict=True))
    # frames are copies: a later frame does not overwrite an earlier one
    assert np.any(frames[0] != frames[-1])


def test_last_frame_is_the_whole_episode_and_matches_a_full_draw():
    env = _env()
    steps = 0
    while True:
        _, _, terminated, truncated, _ = env.step(ACTION)
        steps += 1
        frame = env.render()
        if terminated or truncated:
            break
    lengths = _trace_lengths(env)
    assert set(lengths) == {"omega_e", "omega_c", "omega_e set-point", "omega_c set-point",
                            "x_to", "x_to_ref"}
    assert all(n == steps + 1 for n in lengths.values()), lengths     # reset row + steps
    ren = env.unwrapped._renderer
    history = np.array(env.unwrapped._history)
    np.testing.assert_array_equal(ren.lines["omega_e"].get_xdata(), history[:, 0])
    np.testing.assert_array_equal(ren.lines["x_to_ref"].get_ydata(), history[:, 6])
    # the incremental frame is what a from-scratch draw of the same figure shows
    full = ren.full_frame()
    assert np.mean(np.any(full != frame, axis=2)) < 1e-3


def test_full_frame_differs_when_traces_are_missing():
    """The pixel comparison above can fail: a frame without the newest rows differs."""
    env = _env()
    for _ in range(60):
        env.step(ACTION)
    env.render()
    early = env.unwrapped._renderer.full_frame()
    for _ in range(60):
        env.step(ACTION)
    late = env.render()
    assert np.mean(np.any(early != late, axis=2)) > 1e-3


def test_reset_clears_the_traces():
    env = _env()
    for _ in range(50):
        env.step(ACTION)
    long_frame = env.render()
    assert set(_trace_lengths(env).values()) == {51}
    env.reset(seed=0)
    fresh = env.render()
    assert set(_trace_lengths(env).values()) == {1}
    env.step(ACTION)
    env.render()
    assert set(_trace_lengths(env).values()) == {2}
    assert np.any(fresh != long_frame)
    # the frame after reset is the same as a new env's first frame
    assert np.array_equal(fresh, _env().render())


def test_frame_k_does_not_replot_or_redraw_the_axes():
    env = _env()
    env.step(ACTION)
    env.render()                                    # first frame: builds the figure
    plot, draw, fig_draw = Axes.plot, Axes.draw, Figure.draw
    with mock.patch.object(Axes, "plot", autospec=True, side_effect=plot) as m_plot, \
            mock.patch.object(Axes, "draw", autospec=True, side_effect=draw) as m_draw, \
            mock.patch.object(Figure, "draw", autospec=True, side_effect=fig_draw) as m_fig:
        for _ in range(20):
            env.step(ACTION)
            env.render()
    assert m_plot.call_count == 0, "a frame plotted new lines"
    assert m_draw.call_count == 0, "a frame redrew the axes from scratch"
    assert m_fig.call_count == 0, "a frame redrew the figure from scratch"
    assert env.unwrapped._renderer.background_draws == 1


def test_axis_limits_are_fixed_from_the_parameters():
    env = _env("ClutchGym/LaunchUpshift-v0")
    core = env.unwrapped.core
    limits = nominal_limits(core)
    assert limits["time"][0] < 0 < 10.0 < limits["time"][1]          # 1000 steps of 0.01 s
    assert limits["speed"][1] > core.params.scenario.upshift_start_speed_rad_s
    assert limits["x_to"][0] < core.params.actuator.stroke_min_mm
    assert limits["x_to"][1] > core.params.actuator.stroke_max_mm
    env.render()
    ren = env.unwrapped._renderer
    before = (ren.ax_w.get_xlim(), ren.ax_w.get_ylim(), ren.ax_x.get_ylim())
    for _ in range(30):
        env.step(np.float32([0.0, 0.0]))
        env.render()
    assert (ren.ax_w.get_xlim(), ren.ax_w.get_ylim(), ren.ax_x.get_ylim()) == before


def test_trace_leaving_the_limits_widens_the_axis():
    env = _env("ClutchGym/Launch-v0")
    core = env.unwrapped.core
    ren = EpisodeRenderer(core)
    history = [core.trajectory_row(0)]
    ren.render(history, core.states[0])
    top = ren.ax_w.get_ylim()[1]
    row = list(history[0])
    row[1] = 2.0 * top                                # omega_e above the fixed limit
    history.append(tuple(row))
    frame = ren.render(history, core.states[0])
    assert ren.ax_w.get_ylim()[1] > 2.0 * top
    assert ren.background_draws == 2
    assert np.mean(np.any(ren.full_frame() != frame, axis=2)) < 1e-3
    ren.clear()                                       # a new episode: nominal limits again
    assert ren.ax_w.get_ylim()[1] == pytest.approx(top)


def test_render_without_render_mode_is_none():
    env = gymnasium.make("ClutchGym/Launch-v0")
    env.reset(seed=0)
    assert env.render() is None
