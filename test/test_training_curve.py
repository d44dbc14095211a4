"""blur-imu-train-curve draws the logs of resumed runs and refuses misaligned logs with a clear message."""

import math

import pytest

from blur_imu_ros.training.curve import main, read_log, step_offsets


def write_run(folder, first_step: int, rows: int, misaligned: bool = False) -> None:
    folder.mkdir(parents=True)
    lines = ["step,seconds,lr,orientation,length,depth,epe,pose,loss"]
    for k in range(rows):
        step = first_step + 50 * (k + 1)
        pose = "nan" if step < 100 else "1.5"
        extra = ",9" if misaligned else ""
        lines.append(f"{step},{step / 3},0.001,{2.7 - 0.01 * k},2.2,0.6,5.0,{pose},6.0{extra}")
    (folder / "train_log.csv").write_text("\n".join(lines) + "\n")
    (folder / "val_log.csv").write_text(
        "step,seconds,val_epe,val_epe_zero,val_absrel,val_rot_ratio_gt_sign\n"
        f"{first_step + 50 * rows},1,2.7,3.4,0.8,0.8\n"
    )


def test_curve_of_two_runs_is_written(tmp_path) -> None:
    write_run(tmp_path / "a", 0, 10)
    write_run(tmp_path / "b", 500, 10)
    out = tmp_path / "curve.png"
    assert main([str(tmp_path / "a"), str(tmp_path / "b"), "--output", str(out)]) == 0
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and out.stat().st_size > 10_000
    log = read_log(tmp_path / "a" / "train_log.csv")
    assert math.isnan(log["pose"][0]) and log["pose"][-1] == 1.5


def test_misaligned_log_is_refused_with_the_reason(tmp_path, capsys) -> None:
    write_run(tmp_path / "bad", 0, 3, misaligned=True)
    assert main([str(tmp_path / "bad"), "--output", str(tmp_path / "x.png")]) == 1
    assert "misaligned" in capsys.readouterr().err


def test_folder_without_a_log_is_a_usage_error(tmp_path, capsys) -> None:
    with pytest.raises(SystemExit):
        main([str(tmp_path), "--output", str(tmp_path / "x.png")])
    assert "no train_log.csv" in capsys.readouterr().err


def test_a_warm_started_run_continues_after_the_run_it_started_from() -> None:
    # fresh 0-8000, resumed 8000-10000, warm start counting 0-7900 again, then that run resumed
    runs = [[50.0, 8000.0], [8050.0, 10000.0], [50.0, 7000.0], [7050.0, 7900.0]]
    assert step_offsets(runs) == [0.0, 0.0, 10000.0, 10000.0]
