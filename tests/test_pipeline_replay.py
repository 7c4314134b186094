"""estac-replay on recordings and video files of synthetic gel sequences with known strain."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from estac.core.recording import Recorder
from estac.pipeline.replay import main, replay_strain
from estac.tactile.strain import strain_px
from estac.tactile.synthetic import press_and_wiggle_sequence

N_FRAMES = 40


@pytest.fixture(scope="module")
def sequence():
    return list(press_and_wiggle_sequence(N_FRAMES, seed=5, max_corner_motion_px=6.0))


def test_replayed_strain_follows_the_true_corner_motion(sequence):
    replayed = replay_strain([f.image for f in sequence])
    truth = np.array([strain_px(f.corners_px, sequence[0].corners_px) for f in sequence])
    truth = np.where(truth < 3.0, 0.0, truth)  # the deadband
    assert truth.max() > 6.0
    near_threshold = np.abs(truth - 3.0) < 0.1
    assert np.abs(replayed - truth)[~near_threshold].max() < 0.1


def _record(path, sequence, logged, cut=None):
    with Recorder(path, {"object": "synthetic"}) as recorder:
        for frame, strain in zip(sequence, logged, strict=True):
            recorder.write_image("/tactile/image", frame.t_s, frame.image, frame_id="gel")
            recorder.write("/insertion", frame.t_s, {"t_s": frame.t_s, "strain_px": strain})
    if cut:
        path.write_bytes(path.read_bytes()[: int(len(path.read_bytes()) * cut)])


def test_recording_replays_to_the_logged_strain_also_when_cut_short(sequence, tmp_path, capsys):
    logged = replay_strain([f.image for f in sequence])
    _record(tmp_path / "whole.mcap", sequence, logged)
    assert main([str(tmp_path / "whole.mcap"), "--json", "--plot", str(tmp_path / "s.png")]) == 0
    figures = json.loads(capsys.readouterr().out)
    assert figures["tactile_frames"] == N_FRAMES and not figures["truncated"]
    assert figures["strain_px_logged_max"] == pytest.approx(float(logged.max()))
    # recorded as JPEG q95: the replay differs from the log by a small fraction of a pixel
    assert figures["strain_px_abs_diff_max"] < 0.3
    assert figures["vision"] is None and figures["result"] is None
    assert (tmp_path / "s.png").stat().st_size > 5_000

    _record(tmp_path / "cut.mcap", sequence, logged, cut=0.6)
    assert main([str(tmp_path / "cut.mcap"), "--json"]) == 0
    figures = json.loads(capsys.readouterr().out)
    assert figures["truncated"] and 5 < figures["tactile_frames"] < N_FRAMES


def test_video_file_replays_through_the_gelsight_reader(sequence, tmp_path, capsys):
    path = tmp_path / "gel.avi"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 15, (320, 240))
    for frame in sequence:
        writer.write(cv2.cvtColor(frame.image, cv2.COLOR_GRAY2BGR))
    writer.release()
    assert main([str(path), "--json"]) == 0
    figures = json.loads(capsys.readouterr().out)
    assert figures["kind"] == "tactile-video" and figures["tactile_frames"] == N_FRAMES
    expected = replay_strain([f.image for f in sequence]).max()
    assert figures["strain_px_replayed_max"] == pytest.approx(expected, abs=0.5)


def test_bad_paths_are_one_line_errors(tmp_path, capsys):
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"garbage" * 20)
    for argv, needle in (([str(junk)], "not a readable MCAP"),
                         ([str(tmp_path / "missing.mcap")], "nothing to replay"),
                         ([str(tmp_path)], "--object is needed")):
        assert main(argv) == 2
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and needle in err
