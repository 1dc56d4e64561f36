"""``supply-env render``: the video of one episode (training/render.py, supply_env/viz/video.py)."""

from __future__ import annotations

import shutil

import matplotlib

matplotlib.use("Agg")

import numpy as np  # noqa: E402
import pytest  # noqa: E402
from PIL import Image, ImageSequence  # noqa: E402

import supply_env  # noqa: E402
from supply_env import cli  # noqa: E402
from supply_env.viz import video  # noqa: E402

pytest.importorskip("yaml")  # training.config reads the hyperparameter YAML (the train extra)

from supply_env.training import evaluate, render  # noqa: E402


def one_error_line(capsys) -> str:
    """The error the last command printed: exactly one line on stderr, no traceback."""
    captured = capsys.readouterr()
    assert captured.err.count("\n") == 1 and "Traceback" not in captured.err, captured.err
    assert captured.err.startswith("supply-env render: error: "), captured.err
    return captured.err


def gif_frames(path) -> list[np.ndarray]:
    with Image.open(path) as image:
        return [np.asarray(frame.convert("RGB")) for frame in ImageSequence.Iterator(image)]


def reset_frame(scenario: str, seed: int) -> np.ndarray:
    env = supply_env.parallel_env(scenario=scenario, render_mode="rgb_array")
    env.reset(seed=seed)
    frame = env.render()
    env.close()
    assert frame is not None
    return frame


def test_a_gif_of_qp_has_a_frame_per_every_steps_and_after_the_last(tmp_path, capsys):
    """5 steps with --every 2: frames at steps 0, 2, 4 and 5 (the last), each the env's frame."""
    out = tmp_path / "qp.gif"
    argv = ["render", "--policy", "qp", "--scenario", "paper1", "--seed", "3", "--max-cycles", "5"]
    assert cli.main([*argv, "--every", "2", "--fps", "5", "--out", str(out), "--progress-bar", "false"]) == 0
    assert f"{out}: 4 frames" in capsys.readouterr().out
    frames = gif_frames(out)
    first = reset_frame("paper1", 3)
    assert len(frames) == 4
    assert all(frame.shape == first.shape for frame in frames)
    # a 256-colour palette per frame, no dithering: each pixel within a few levels of the original
    assert np.abs(frames[0].astype(int) - first.astype(int)).mean() < 3.0
    assert np.abs(frames[-1].astype(int) - first.astype(int)).mean() > 0.1  # the robots moved
    with Image.open(out) as image:
        assert image.info["duration"] == 200  # ms per frame at 5 fps
    assert list(tmp_path.iterdir()) == [out]  # no temporary file left beside it


def test_a_committed_model_renders(tmp_path):
    pytest.importorskip("stable_baselines3")
    out = tmp_path / "model.gif"
    cfg = render.RenderConfig(policy="default", max_cycles=3, every=1, out=str(out), progress_bar=False)
    result = render.render(cfg)
    assert (result["frames"], result["steps"]) == (4, 3)
    assert len(gif_frames(out)) == 4
    assert np.isfinite(result["J_final"]) and result["J_final"] > 0


def test_a_run_folder_stands_for_its_final_model(tmp_path):
    model = evaluate.default_model_path("default")
    for suffix in (".zip", ".vecnormalize.pkl", ".json"):
        shutil.copy(model.with_suffix(suffix), tmp_path / f"model{suffix}")
    assert render.policy_spec(str(tmp_path)) == str(tmp_path / "model.zip")
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(render.ConfigError, match="holds no model.zip"):
        render.policy_spec(str(empty))


def test_a_model_on_another_observation_layout_is_one_line(tmp_path, capsys):
    pytest.importorskip("stable_baselines3")
    argv = ["render", "--policy", "scratch-paper2", "--scenario", "paper1", "--max-cycles", "2"]
    assert cli.main([*argv, "--out", str(tmp_path / "x.gif"), "--progress-bar", "false"]) == 2
    assert "--policy: model 'scratch-paper2' (paper2_ppo_scratch.zip) reads" in one_error_line(capsys)
    assert not (tmp_path / "x.gif").exists()


def test_an_mp4_has_its_frames_and_size(tmp_path):
    imageio_ffmpeg = pytest.importorskip("imageio_ffmpeg")
    out = tmp_path / "qp.mp4"
    cfg = render.RenderConfig(policy="lloyd", max_cycles=4, every=2, out=str(out), progress_bar=False)
    result = render.render(cfg)
    reader = imageio_ffmpeg.read_frames(str(out))
    meta = reader.__next__()
    frames = list(reader)
    height, width = result["size"]
    assert tuple(meta["size"]) == (width, height)
    assert len(frames) == result["frames"] == 3


@pytest.mark.parametrize(
    ("flags", "message"),
    [
        (["--out", "runs/x.avi"], "--out must end in .gif or .mp4, got 'runs/x.avi'"),
        (["--policy", "nope"], "--policy: unknown policy 'nope' (valid: qp,"),
        (["--policy", "missing.zip"], "--policy: model file 'missing.zip' does not exist"),
        (["--every", "0"], "--every must be a positive integer, got 0"),
        (["--scenario", "mpe2_simple_spread"], "--scenario must be one of"),
    ],
)
def test_bad_input_is_one_line_with_exit_code_2(flags, message, capsys):
    assert cli.main(["render", *flags]) == 2
    assert message in one_error_line(capsys)


def test_a_missing_writer_is_one_line(monkeypatch, capsys):
    monkeypatch.setitem(video._MODULES, ".mp4", "no_such_module_for_the_test")
    assert cli.main(["render", "--out", "runs/x.mp4"]) == 2
    assert "--out writing .mp4 needs imageio-ffmpeg, which is not installed: pip install" in one_error_line(capsys)


def test_the_writer_refuses_frames_of_another_size(tmp_path):
    with pytest.raises(ValueError, match="frame 1 is 4x6 pixels, the first was 4x4"):
        with video.VideoWriter(tmp_path / "x.gif") as writer:
            writer.append(np.zeros((4, 4, 3), np.uint8))
            writer.append(np.zeros((4, 6, 3), np.uint8))
    assert list(tmp_path.iterdir()) == []  # neither the video nor its temporary file
