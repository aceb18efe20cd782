"""refigure redraws days.png only from traces that are the report's own: a re-run whose bill or MMP
differs from its runs.csv row by one bit is refused; a folder without a grid's report is refused."""

import pandas as pd

from ewh_control.experiment import refigure


def test_a_rerun_must_equal_its_runs_csv_row_to_the_last_bit():
    frame = pd.DataFrame([{"house": "house1", "controller": "expert_ppo", "run": 0, "bill_eur": 865.1979959211717,
                           "mmp_kw": 4.100744890848796},
                          {"house": "house1", "controller": "expert_ppo", "run": 1, "bill_eur": 870.0, "mmp_kw": 4.2}])
    same = {"bill_eur": 865.1979959211717, "mmp_kw": 4.100744890848796}
    assert refigure._check(frame, "house1", "expert_ppo", same) is None
    off = {**same, "bill_eur": 865.1979959211718}
    assert refigure._check(frame, "house1", "expert_ppo", off) == (
        "house1 expert_ppo run 0: bill_eur 865.1979959211718 vs runs.csv 865.1979959211717")


def test_a_folder_without_a_report_is_refused_in_one_line(tmp_path, capsys):
    assert refigure.main(["--report", str(tmp_path), "--work", str(tmp_path / "work")]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"error: {tmp_path}: no readable runs.csv and config.json") and err.count("\n") == 1
    assert not (tmp_path / "work").exists() and not (tmp_path / "days.png").exists()
