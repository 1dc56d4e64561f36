"""Rendering: PettingZoo's render_test, frame format, the drawing itself, RecordVideo.

The frame time (budget 100 ms) is measured by ``benchmarks/bench_render.py``, not here."""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
import time

import matplotlib

matplotlib.use("Agg")  # headless: "human" mode is refused (see test_human_mode_without_a_display...)

import gymnasium  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402
from gymnasium.utils.env_checker import check_env  # noqa: E402
from gymnasium.utils.passive_env_checker import env_render_passive_checker  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402

import supply_env  # noqa: E402, F401
from supply_env.envs.parallel import SCENARIO_NAMES, parallel_env  # noqa: E402
from supply_env.maths.coverage import evaluate  # noqa: E402
from supply_env.problem import scenarios
from supply_env.viz import plotting  # noqa: E402

# --- "human": a live pyplot window under a virtual display, and refused without one -------------
# PettingZoo's render_test builds the env with render_mode="human" first, and Gymnasium's checker
# builds it in every listed mode, so both need a display: they run in a subprocess with TkAgg on
# an Xvfb server (CI installs xvfb; without it these tests skip, or fail when
# SUPPLY_ENV_REQUIRE_DISPLAY=1 says the display is expected).
HUMAN_SCRIPT = r"""
import sys
import gymnasium
import matplotlib.pyplot as plt
import numpy as np
import pettingzoo
from gymnasium.utils.env_checker import check_env
from pettingzoo.test import render_test

import supply_env

assert plt.get_backend().lower() == "tkagg", plt.get_backend()
# a human frame waits 1 / render_fps for the window's event loop, so one id each (the square,
# the 3:1 arena) keeps this short
render_test(lambda render_mode=None: pettingzoo.make(
    "aec", "supply_env/SupplyCoveragePaper2-v0", max_cycles=2, render_mode=render_mode))
check_env(gymnasium.make("supply_env/SupplyCoverageHardware1-v0", max_cycles=4, render_mode="rgb_array").unwrapped)

env = supply_env.parallel_env(scenario="paper2", render_mode="human")
env.reset(seed=0)  # human mode draws on reset and step by itself
env.step({a: np.array([1.0, 0.0], dtype=np.float32) for a in env.agents})
assert env.render() is None
window = env._renderer._fig.canvas.manager.window  # the Tk toplevel of the figure
window.update()
assert window.winfo_ismapped() and window.winfo_width() > 100, (window.winfo_ismapped(), window.winfo_width())
pixels = np.asarray(env._renderer._fig.canvas.buffer_rgba())[..., :3]
assert len(np.unique(pixels.reshape(-1, 3), axis=0)) > 100  # the heat map, not a blank window
env.close()
assert plt.get_fignums() == []  # close() closes the window
print("human mode ok")
"""


@pytest.fixture(scope="module")
def virtual_display():
    if shutil.which("Xvfb") is None:
        if os.environ.get("SUPPLY_ENV_REQUIRE_DISPLAY") == "1":
            pytest.fail("SUPPLY_ENV_REQUIRE_DISPLAY=1 but Xvfb is not installed (apt-get install xvfb)")
        pytest.skip("Xvfb is not installed: the human-mode window cannot be tested")
    number = 90 + os.getpid() % 100
    server = subprocess.Popen(
        ["Xvfb", f":{number}", "-screen", "0", "1024x768x24", "-nolisten", "tcp"],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    socket = f"/tmp/.X11-unix/X{number}"
    deadline = time.monotonic() + 20
    while not os.path.exists(socket) and time.monotonic() < deadline and server.poll() is None:
        time.sleep(0.1)
    if not os.path.exists(socket):
        server.kill()
        pytest.fail(f"Xvfb did not start on :{number}")
    yield f":{number}"
    server.terminate()
    server.wait(timeout=10)


def test_human_mode_opens_a_live_window_and_passes_the_render_checkers(virtual_display):
    env = {**os.environ, "DISPLAY": virtual_display, "MPLBACKEND": "TkAgg"}
    run = subprocess.run([sys.executable, "-c", HUMAN_SCRIPT], env=env, capture_output=True, text=True, timeout=600)
    assert run.returncode == 0 and "human mode ok" in run.stdout, run.stdout[-2000:] + run.stderr[-4000:]


def test_rgb_array_passes_gymnasiums_render_check():
    """Without a display, Gymnasium's own render check of the rgb_array frames (the checker's
    loop over every listed mode needs one, see above)."""
    env = gymnasium.make("supply_env/SupplyCoveragePaper2-v0", max_cycles=4, render_mode="rgb_array").unwrapped
    check_env(env, skip_render_check=True)
    env_render_passive_checker(env)


@pytest.mark.parametrize("scenario", ["paper1", "hardware1"])
def test_frames_are_fixed_size_uint8_and_show_the_configuration(scenario):
    env = parallel_env(scenario=scenario, render_mode="rgb_array")
    env.reset(seed=0)
    first = env.render()
    assert first.dtype == np.uint8 and first.ndim == 3 and first.shape[2] == 3
    xmin, ymin, xmax, ymax = env.scenario.bounds
    # the frame's aspect follows the region (the square is about square; the arena 3:1 wide)
    assert (first.shape[0] < first.shape[1] / 1.8) == (xmax - xmin > 2 * (ymax - ymin))
    assert len(np.unique(first.reshape(-1, 3), axis=0)) > 100  # a heat map, not a blank canvas
    env.step({a: np.array([1.0, 0.0]) for a in env.agents})
    moved = env.render()
    assert moved.shape == first.shape and not np.array_equal(moved, first)
    env.reset(seed=1)  # a new scenario (paper 1: a new team) keeps the frame size (videos)
    assert env.render().shape == first.shape
    env.close()


def test_blitted_frames_follow_the_robots():
    env = parallel_env(scenario="paper2", render_mode="rgb_array")
    env.reset(seed=0)
    env.render()
    env.step({a: np.array([0.0, 1.0]) for a in env.agents})
    env.render()
    art = env._renderer._artists
    np.testing.assert_allclose(art["robots"].get_offsets(), env.positions)
    cov = env.coverage
    js, idx = np.nonzero(cov.member)
    np.testing.assert_allclose(art["centroids"].get_offsets(), cov.centroid[js, idx])
    assert len(art["cells"]) == env.scenario.num_demands


def test_human_mode_without_a_display_is_rejected_with_the_reason():
    """Under Agg a "human" window would never appear: both views refuse it at construction."""
    import gymnasium

    message = r"render_mode='human' needs an interactive matplotlib backend .* 'Agg'; use render_mode='rgb_array'"
    with pytest.raises(ValueError, match=message):
        parallel_env(scenario="paper2", render_mode="human")
    with pytest.raises(ValueError, match=message):
        gymnasium.make("supply_env/SupplyCoveragePaper2-v0", render_mode="human")


def test_render_without_mode_warns_and_returns_none():
    env = parallel_env()
    env.reset(seed=0)
    with pytest.warns(UserWarning, match="render_mode"):
        assert env.render() is None


def test_draw_configuration_layers():
    sc = scenarios.paper(1, seed=3)
    cov = evaluate(sc, sc.positions)
    fig = Figure()
    ax = fig.add_subplot()
    art = plotting.draw_configuration(ax, sc, sc.positions, cov, colorbar=True, title="t = 0")
    assert art["density"] is not None and art["colorbar"] is not None
    assert art["density"].norm.vmax / art["density"].norm.vmin == pytest.approx(1e6)  # 6 decades, log
    assert len(art["cells"]) == sc.num_demands
    assert [len(lc.get_segments()) for lc in art["cells"]] == list(cov.member.sum(axis=1))
    np.testing.assert_allclose(art["robots"].get_offsets(), sc.positions)
    np.testing.assert_allclose(art["demands"].get_offsets(), sc.demand_locations)
    assert [t.get_text() for t in art["demand_labels"]] == ["[75, 0]", "[20, 60]"]
    assert len(art["robot_labels"]) == sc.num_robots
    # without a coverage it evaluates one; layers can be switched off
    art = plotting.draw_configuration(fig.add_subplot(), sc, sc.positions, show_density=False, show_labels=False)
    assert art["density"] is None and not art["robot_labels"] and len(art["cells"]) == 2


def test_total_density_is_eq_6_to_8():
    sc = scenarios.paper(1, seed=0)
    q = np.random.default_rng(0).uniform(-1, 1, (50, 2))
    p, mu, d, s = sc.positions, sc.demand_locations, sc.demands, sc.supplies
    expected = np.zeros(len(q))
    for j in range(sc.num_demands):  # direct formula; no underflow on the paper's square
        kernel = lambda x: np.exp(-np.sum(x**2, axis=-1) / sc.sigma)  # noqa: E731 (Sigma = I)
        D = d[j].sum() * kernel(q - mu[j])
        S = sum(s[i, d[j] > 0].sum() * kernel(q - p[i]) for i in range(sc.num_robots) if sc.membership[j, i])
        expected += D / S
    np.testing.assert_allclose(plotting.total_density(sc, p, q), expected, rtol=1e-12)


def test_record_video_on_the_gymnasium_view(tmp_path):
    pytest.importorskip("moviepy")
    env = gymnasium.make("supply_env/SupplyCoveragePaper2-v0", render_mode="rgb_array", max_episode_steps=4)
    env = gymnasium.wrappers.RecordVideo(
        env, str(tmp_path / "videos"), episode_trigger=lambda episode: True, disable_logger=True
    )
    env.reset(seed=0)
    done = False
    while not done:
        _, _, terminated, truncated, _ = env.step(env.action_space.sample())
        done = terminated or truncated
    env.close()
    videos = list((tmp_path / "videos").glob("*.mp4"))
    assert len(videos) == 1 and videos[0].stat().st_size > 1000
    # many players refuse yuv444p or odd sizes: the frames are even-sized, so moviepy's
    # libx264 writer picks yuv420p (read back with the ffmpeg that moviepy itself uses)
    imageio_ffmpeg = pytest.importorskip("imageio_ffmpeg")
    probe = subprocess.run(
        [imageio_ffmpeg.get_ffmpeg_exe(), "-hide_banner", "-i", str(videos[0])], capture_output=True, text=True
    )
    stream = re.search(r"Video: h264.*?, (yuv\w+)\(.*?, (\d+)x(\d+)", probe.stderr)
    assert stream is not None, probe.stderr
    assert stream.group(1) == "yuv420p"
    assert int(stream.group(2)) % 2 == 0 and int(stream.group(3)) % 2 == 0


@pytest.mark.parametrize("scenario", SCENARIO_NAMES)
def test_frames_are_even_sized_with_labelled_axes_and_a_legend(scenario):
    env = parallel_env(scenario=scenario, render_mode="rgb_array")
    env.reset(seed=0)
    frame = env.render()
    assert frame.shape[0] % 2 == 0 and frame.shape[1] % 2 == 0
    fig, ax = env._renderer._fig, env._renderer._ax
    assert ax.get_xlabel() == "x (m)" and ax.get_ylabel() == "y (m)"
    (legend,) = fig.legends
    labels = [t.get_text() for t in legend.get_texts()]
    assert labels[:3] == ["robot [supplies]", "demand [amounts]", "cell centroid"]
    assert sum(label.startswith("cells, demand") for label in labels) == env.scenario.num_demands
    env.close()


@pytest.mark.parametrize("scenario", SCENARIO_NAMES)
def test_labels_stay_inside_the_axes_while_robots_move(scenario):
    """Corners included: a label never leaves the plot (it used to clip at the corners)."""
    env = parallel_env(scenario=scenario, render_mode="rgb_array")
    env.reset(seed=2)
    rng = np.random.default_rng(2)
    for _ in range(4):
        env.render()
        ax = env._renderer._ax
        (xlo, xhi), (ylo, yhi) = ax.get_xlim(), ax.get_ylim()
        corners = np.concatenate([path.vertices[:4] for path in env._renderer._artists["label_boxes"].get_paths()])
        assert np.all((corners[:, 0] >= xlo) & (corners[:, 0] <= xhi) & (corners[:, 1] >= ylo) & (corners[:, 1] <= yhi))
        env.step({a: rng.uniform(-1, 1, 2) for a in env.agents})
    env.close()


def test_place_labels_avoids_overlaps_and_the_edges():
    """Four robots in the corners of the unit square and two close together in the middle:
    every label inside the limits, none overlapping another."""
    anchors = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0], [0.5, 0.5], [0.52, 0.5]])
    sizes = np.full((6, 2), [0.2, 0.06])
    points, has, vas, boxes = plotting.place_labels(anchors, sizes, 0.02, (0.0, 0.0, 1.0, 1.0), np.zeros((0, 4)))
    assert np.all(boxes[:, :2] >= 0.0) and np.all(boxes[:, 2:] <= 1.0)
    for i in range(6):
        others = np.delete(boxes, i, axis=0)
        assert plotting._overlap_area(boxes[i], others).max() == 0.0
    assert (has[0], has[2]) == ("left", "right")  # left corners: labels to the right; right corners: to the left
