"""``kst-ctl trajectory preview``: the PNG and the printed velocity shares."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from controller.trajectories import load_trajectory
from controller.trajectories.cli import main, preview

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def test_preview_writes_a_png_and_reports_the_largest_velocity_share(tmp_path: Path) -> None:
    report = preview("drinking", tmp_path / "drinking.png")
    assert (tmp_path / "drinking.png").read_bytes().startswith(PNG_SIGNATURE)
    assert report.max_velocity_share == pytest.approx(report.velocity_share.max())
    assert report.max_velocity_joint == f"A{int(np.argmax(report.velocity_share)) + 1}"
    assert 0.1 < report.max_velocity_share < 0.5
    assert report.max_position_error_m is not None
    assert report.max_position_error_m < 1e-5
    assert report.position_margin_rad.min() > np.deg2rad(5.0)


def test_cli_prints_the_largest_joint_velocity(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "circle.png"
    assert main(["preview", "circle", "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "largest joint velocity: A" in printed
    assert "% of its limit" in printed
    assert f"wrote {out}" in printed
    assert out.read_bytes().startswith(PNG_SIGNATURE)


def test_cli_previews_a_saved_trajectory(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    load_trajectory("circle").save(tmp_path / "circle.npz")
    assert main(["preview", str(tmp_path / "circle.npz"), "--out", str(tmp_path / "c.png")]) == 0
    assert "largest joint velocity" in capsys.readouterr().out


def test_cli_refuses_an_unknown_name_with_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["preview", "square", "--out", str(tmp_path / "x.png")]) == 1
    error = capsys.readouterr().err
    assert error.count("\n") == 1
    assert "unknown trajectory 'square'" in error
