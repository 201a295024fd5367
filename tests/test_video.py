"""Videos: the overlay's text drawn once on a dark box (no offset shadow doubling each glyph), two drives side
by side frame by frame (the shorter holding its last frame), and a failed video never left under its name."""

import imageio.v2 as imageio
import numpy as np
import pytest

from lkbench.video import Mp4Writer, SideBySide, draw_text_box, label_bar


def test_the_overlay_is_white_text_on_a_darkened_box_with_nothing_darker_than_the_box():
    frame = np.full((256, 256, 3), 200, np.uint8)
    draw_text_box(frame, ["t  5.0 s", "offset -0.00 m (est +0.01)", "speed 19.7 km/h"], 0.45)
    box = frame[frame.min(axis=2) < 200]
    shade = int(200 * 0.3)
    # A dark outline (a thicker pass under the white one) would put pixels below the box's own shade.
    assert box.min() >= shade and (box == shade).all(axis=1).sum() > 0.5 * len(box)
    assert (frame > 250).all(axis=2).sum() > 100  # the text itself, in white
    assert (frame[200:] == 200).all()  # below the box the picture is untouched


def test_a_label_that_does_not_fit_its_panel_is_written_smaller_in_a_bar_of_the_same_height():
    short, long = label_bar(128, "pid", 0.45), label_bar(128, "blip-fuseppo (captioner learned) seed 4", 0.45)
    assert short.shape == long.shape and short.shape[0] % 2 == 0
    assert (long[:, -1] == 32).all() and (long[:, 3] != 32).any()  # it starts at the margin, nothing is cut off


def _frames(count, size, value):
    return [np.full((size, size, 3), value + 30 * i, np.uint8) for i in range(count)]


def test_side_by_side_pairs_frame_i_with_frame_i_and_holds_the_shorter_drives_last(tmp_path):
    path = tmp_path / "pair.mp4"
    with Mp4Writer(path, fps=10) as writer:
        beside = SideBySide(writer, _frames(5, 96, 100), ("left", "right"))
        for frame in _frames(3, 64, 10):
            beside.append(frame)
        beside.finish()
    frames = imageio.mimread(path)
    bar = label_bar(64, "left", 0.35 * 0.7).shape[0]
    assert len(frames) == 5 and frames[0].shape == (64 + bar, 64 + 4 + 64, 3)  # the right panel scaled to 64 px
    left = [int(np.median(f[bar:, :64])) for f in frames]
    right = [int(np.median(f[bar:, 68:])) for f in frames]
    # flat grey panels, within the video's rounding (RGB to 4:2:0 YUV and back)
    np.testing.assert_allclose(left, [10, 40, 70, 70, 70], atol=3)
    np.testing.assert_allclose(right, [100, 130, 160, 190, 220], atol=3)


def test_a_video_whose_drive_failed_is_not_left_under_its_name(tmp_path):
    path = tmp_path / "failed.mp4"
    with pytest.raises(RuntimeError), Mp4Writer(path, fps=10) as writer:
        writer.append(np.zeros((32, 32, 3), np.uint8))
        raise RuntimeError("the drive failed")
    assert list(tmp_path.iterdir()) == []
