"""Frame sources chosen by one --camera string, and `fastvg collect` writing an ImageFolder tree."""

import os
import subprocess
import sys

import numpy as np
import pytest

from conftest import generated_path, generated_tree
from fastvg.errors import CameraError
from fastvg.vision.frames import ImageFolderCamera, OpenCVCamera, SimulatedCamera, StillImage, open_camera
from fastvg.vision.preprocess import load_image


def test_sim_camera_shows_what_it_is_told():
    with open_camera("sim") as cam:
        assert isinstance(cam, SimulatedCamera) and cam.read() is None
        shown = cam.show(generated_path("cup", 3))
        assert np.array_equal(cam.read(), shown) and np.array_equal(cam.read(), shown)
        cam.clear()
        assert cam.read() is None


def test_image_and_dir_sources(tmp_path):
    still = open_camera(f"image:{generated_path('pen', 0)}")
    assert isinstance(still, StillImage)
    assert np.array_equal(still.read(), load_image(generated_path("pen", 0)))
    cam = open_camera(f"dir:{generated_tree(tmp_path, {'pen': 20}) / 'pen'}")
    assert isinstance(cam, ImageFolderCamera)
    frames = list(cam)
    assert len(frames) == 20  # natural order: pen0, pen1, ..., pen10, ...
    assert np.array_equal(frames[2], load_image(generated_path("pen", 2)))
    assert np.array_equal(frames[10], load_image(generated_path("pen", 10)))


def test_video_file_through_opencv(tmp_path):
    import cv2

    path = tmp_path / "clip.avi"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 5, (224, 224))
    for i in range(4):
        writer.write(load_image(generated_path("banana", i))[:, :, ::-1].copy())
    writer.release()
    with open_camera(str(path)) as cam:
        assert isinstance(cam, OpenCVCamera)
        frames = list(cam)
    assert len(frames) == 4 and frames[0].shape == (224, 224, 3)
    # RGB order kept: within JPEG error of the source
    assert np.abs(frames[0].astype(int) - load_image(generated_path("banana", 0)).astype(int)).mean() < 8


@pytest.mark.parametrize(
    "spec,message",
    [
        ("7", "Cannot open camera device 7"),
        ("dir:/nonexistent", "No such folder"),
        ("image:/nonexistent.png", "No such image"),
        ("webcam please", "Unknown camera"),
        ("/nonexistent/holiday.mp4", "No video file '/nonexistent/holiday.mp4': it does not exist"),
        ("holiday.avi", "No video file 'holiday.avi': it does not exist"),
    ],
)
def test_missing_cameras_say_what_to_pass(spec, message):
    with pytest.raises(CameraError, match=message) as exc:
        open_camera(spec)
    assert "--camera" in str(exc.value) or "dir:" in str(exc.value)


def test_collect_writes_a_224_tree(tmp_path):
    env = {**os.environ, "FASTVG_PROGRESS": "0"}
    boots = generated_tree(tmp_path / "src", {"boot": 4}) / "boot"
    out = subprocess.run(
        [
            sys.executable,
            "-m",
            "fastvg",
            "collect",
            "--camera",
            f"dir:{boots}",
            "--label",
            "Rain Boot",
            "--count",
            "3",
            "--every",
            "0",
            "--out",
            str(tmp_path / "tree"),
        ],
        capture_output=True,
        text=True,
        env=env,
        timeout=120,
    )
    assert out.returncode == 0, out.stderr
    files = sorted(p.name for p in (tmp_path / "tree" / "rain_boot").iterdir())
    assert files == ["rain_boot0.png", "rain_boot1.png", "rain_boot2.png"]
    assert load_image(tmp_path / "tree" / "rain_boot" / "rain_boot1.png").shape == (224, 224, 3)


def test_collect_with_a_camera_that_does_not_open_leaves_no_folder(tmp_path):
    env = {**os.environ, "FASTVG_PROGRESS": "0"}
    out = subprocess.run(
        [sys.executable, "-m", "fastvg", "collect", "--camera", f"dir:{tmp_path / 'none'}", "--label", "cup"]
        + ["--count", "1", "--every", "0", "--out", str(tmp_path / "tree")],
        capture_output=True,
        text=True,
        env=env,
        timeout=120,
    )
    assert out.returncode == 2 and len(out.stderr.strip().splitlines()) == 1, out.stderr
    assert not (tmp_path / "tree").exists()
