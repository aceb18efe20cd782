"""Shipped datasets: Table 1 totals, metadata, registry, bit-identical regeneration, command line."""

from datetime import datetime
from zoneinfo import ZoneInfo

import numpy as np
import pytest

from ewh_control.simulation.in_process import make_scenario
from ewh_sim import datasets
from ewh_sim.datasets import BUILTIN_HOUSES, HELDOUT_HOUSES, SHIPPED_HOUSES, builtin_house

BRUSSELS = ZoneInfo("Europe/Brussels")
# Peirelinck et al., Table 1: DHW l/day, sum E^D kWh, sum E^PV kWh.
TABLE_1 = {
    "training": (188.93, 3781.55, 3766.76),
    "house1": (57.7, 2929.57, 7894.09),
    "house2": (116.06, 5966.85, 8269.54),
    "house3": (33.03, 3627.04, 7467.20),
    "house4": (29.05, 3761.71, 8296.90),
    "house5": (185.98, 5335.82, 7920.31),
}


def test_specs_and_registry_name_the_same_datasets():
    assert tuple(datasets.SPECS) == SHIPPED_HOUSES + HELDOUT_HOUSES
    assert SHIPPED_HOUSES == tuple(TABLE_1)
    assert set(BUILTIN_HOUSES) == {"default", *TABLE_1, *HELDOUT_HOUSES}


@pytest.mark.parametrize("name", HELDOUT_HOUSES)
def test_heldout_houses_have_their_own_weather_seed_and_totals(name):
    """Held-out houses: another TRY region than training (1) and house1-5 (5), their own seed."""
    meta, spec = datasets.dataset_meta(name), datasets.SPECS[name]
    assert meta["pv"]["try_region"] not in (1, 5) and "Kassel" in meta["source"]
    assert spec.seed not in {datasets.SPECS[h].seed for h in SHIPPED_HOUSES}
    s = builtin_house(name).summary()
    assert s["days"] == 365 and s["pv_kwh"] == pytest.approx(spec.pv_kwh, rel=0.01)
    assert s["draw_l_per_day"] == pytest.approx(spec.draw_l_per_day, rel=0.01)


@pytest.mark.parametrize("name", TABLE_1)
def test_table_1_totals_within_1_percent(name):
    s = builtin_house(name).summary()
    draw, load, pv = TABLE_1[name]
    assert s["days"] == 365
    assert s["draw_l_per_day"] == pytest.approx(draw, rel=0.01)
    assert s["load_kwh"] == pytest.approx(load, rel=0.01)
    assert s["pv_kwh"] == pytest.approx(pv, rel=0.01)


@pytest.mark.parametrize("name", TABLE_1)
def test_metadata_and_inverter_limit(name):
    meta = datasets.dataset_meta(name)
    assert {"name", "source", "seed", "start", "inverter_w", "pv"} <= meta.keys()
    assert meta["name"] == name and "Deutscher Wetterdienst" in meta["source"]
    house = builtin_house(name)
    assert house.inverter_w == meta["inverter_w"]
    assert house.pv_w.max() <= house.inverter_w
    expected_start = datetime(2021, 1, 1) if name == "training" else datetime(2021, 10, 1)
    assert house.start_s == expected_start.replace(tzinfo=BRUSSELS).timestamp()
    assert house.load_w.min() > 0


def test_training_weather_is_not_the_test_houses_weather():
    regions = {name: datasets.dataset_meta(name)["pv"]["try_region"] for name in TABLE_1}
    assert {regions[f"house{i}"] for i in range(1, 6)} == {5} and regions["training"] == 1
    assert "region 1 (Bremerhaven)" in datasets.dataset_meta("training")["source"]


def test_load_peaks_within_flemish_measurements():
    """VREG measured a 4.37 kW mean monthly peak (16 Jan 2023): no house far above it."""
    for name in TABLE_1:
        peaks = [p for _, p in datasets.monthly_net_peaks_kw(builtin_house(name))]
        assert np.mean(peaks) < 5.5 and max(peaks) < 9.0, name


def test_regeneration_is_bit_identical():
    name = "house3"
    assert datasets.npz_bytes(datasets.generate(name)[0]) == datasets.dataset_path(name).read_bytes()


def test_days_cut_the_first_days_and_beyond_the_data_raises():
    whole = builtin_house("house2")
    part = builtin_house("house2", days=3, seed=0)
    assert len(part) == 288 and part.start_s == whole.start_s
    np.testing.assert_array_equal(part.load_w, whole.load_w[:288])
    with pytest.raises(ValueError, match="beyond dataset 'house2'"):
        builtin_house("house2", days=366)
    with pytest.raises(ValueError, match="days"):
        builtin_house("house2", days=0)


def test_a_shipped_dataset_refuses_another_seed():
    own = datasets.dataset_meta("house4")["seed"]
    assert len(builtin_house("house4", days=1, seed=own)) == 96
    with pytest.raises(ValueError, match="seed"):
        builtin_house("house4", days=1, seed=own + 1)


@pytest.mark.parametrize("name", sorted(BUILTIN_HOUSES))
def test_make_scenario_works_for_every_house(name):
    scenario = make_scenario(house=name, days=1.5, first_day=200)
    assert scenario.n_steps == 144
    assert scenario.house.inverter_w > 0


def test_data_folder_and_week_png_stay_small():
    own = sum(datasets.dataset_path(n).stat().st_size for n in TABLE_1)
    assert own < 2.5e6
    png = datasets.DATA_DIR.parent.parent / "docs" / "house1_week.png"
    assert png.stat().st_size < 200e3


def test_command_line_summary_list_and_plot(tmp_path, capsys):
    assert datasets.main(["summary", "house1"]) == 0
    out = capsys.readouterr().out
    assert "house1: 365 days, PV 7894.09 kWh, load 2929.57 kWh, DHW 57.70 l/day" in out
    assert "2021-10" in out and "2022-09" in out
    assert datasets.main(["list"]) == 0
    assert "default: generated on the fly" in capsys.readouterr().out
    png = tmp_path / "w.png"
    assert datasets.main(["plot", "house5", "--out", str(png), "--first-day", "100"]) == 0
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    with pytest.raises(ValueError, match="first_day"):
        datasets.plot_week("house5", png, first_day=360)


def test_unknown_dataset_lists_known_names():
    with pytest.raises(ValueError, match="nope.*training"):
        datasets.dataset_meta("nope")
