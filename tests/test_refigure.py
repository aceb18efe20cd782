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


def test_scatter_only_needs_runs_csv_alone(tmp_path):
    rows = [{"house": f"house{h}", "controller": c, "run": r, "seed": r, "bill_eur": 900.0 + r, "mmp_kw": 4.0,
             "pretrain_final_year_reward_kw": 0.05 + 0.001 * r, "test_mean_reward_kw": 0.07 + 0.002 * h}
            for h in range(1, 6) for c in ("ppo", "expert_ppo") for r in range(3)]
    rows += [{"house": f"house{h}", "controller": c, "run": 0, "seed": "", "bill_eur": 1000.0, "mmp_kw": 5.0,
              "pretrain_final_year_reward_kw": "", "test_mean_reward_kw": 0.0}
             for h in range(1, 6) for c in ("hc", "rbc13")]
    pd.DataFrame(rows).to_csv(tmp_path / "runs.csv", index=False)
    (tmp_path / "config.json").write_text('{"band": {"t_min_c": 45.0, "t_max_c": 55.0}}')
    assert refigure.main(["--report", str(tmp_path), "--work", str(tmp_path / "work"), "--scatter-only"]) == 0
    assert (tmp_path / "scatter.png").read_bytes()[:4] == b"\x89PNG"
    assert not (tmp_path / "days.png").exists() and not (tmp_path / "work").exists()
