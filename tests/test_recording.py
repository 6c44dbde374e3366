import numpy as np
import pytest

from adhesion.recording import ESTIMATE_COLUMNS, Recording, RecordingError, read_recording, write_recording
from adhesion.scenario import load_scenario
from adhesion.simulate import simulate


@pytest.fixture(scope="module")
def rec():
    sc = load_scenario("ch5_water", {"duration": 0.3, "sensors": {"unmeasured": ["t_load"]}})
    return simulate(sc)


@pytest.mark.parametrize("suffix", [".csv", ".parquet"])
def test_round_trip_is_exact(tmp_path, rec, suffix):
    path = write_recording(tmp_path / f"rec{suffix}", rec)
    back = read_recording(path)
    assert back.names == rec.names
    assert back.equals(rec)
    assert back["roller_count"].dtype == np.int64
    assert np.all(np.isnan(back["t_load"]))
    assert back.metadata["scenario"] == "ch5_water"
    assert back.rate == pytest.approx(10_000)


def small_csv(tmp_path, rows, header="t,i_alpha,i_beta,u_alpha,u_beta,omega_motor"):
    p = tmp_path / "r.csv"
    p.write_text(header + "\n" + "\n".join(rows) + "\n")
    return p


def test_missing_required_column(tmp_path):
    p = small_csv(tmp_path, ["0,1,2,3,4,5"], header="t,i_alpha,i_beta,u_alpha,u_beta,speed")
    with pytest.raises(RecordingError, match="missing required column 'omega_motor'"):
        read_recording(p)


def test_time_not_increasing_names_the_row(tmp_path):
    p = small_csv(tmp_path, ["0.0,1,2,3,4,5", "0.1,1,2,3,4,5", "0.1,1,2,3,4,5"])
    with pytest.raises(RecordingError, match=r"row 3, column 't': time 0.1 does not increase"):
        read_recording(p)


def test_non_numeric_value_names_the_row(tmp_path):
    p = small_csv(tmp_path, ["0.0,1,2,3,4,5", "0.1,1,2,3,4,5", "0.2,1,2,x3,4,5"])
    with pytest.raises(RecordingError, match=r"row 3, column 'u_alpha': 'x3' is not a number"):
        read_recording(p)


def test_empty_cells_are_nan_and_gaps_are_listed(tmp_path):
    p = small_csv(tmp_path, ["0.0,1,2,3,4,5", "0.1,,2,3,4,5", "0.2,1,2,3,4,5", "0.5,1,2,3,4,5", "0.6,1,2,3,4,5"])
    rec = read_recording(p)
    assert np.isnan(rec["i_alpha"][1])
    assert "row 4" in rec.metadata["gaps"]


def test_extra_columns_are_kept(tmp_path):
    p = small_csv(tmp_path, ["0.0,1,2,3,4,5,7"], header="t,i_alpha,i_beta,u_alpha,u_beta,omega_motor,my_signal")
    assert read_recording(p)["my_signal"][0] == 7.0


def test_estimates_with_text_condition(tmp_path):
    est = Recording(
        {
            "t": np.array([0.0, 0.01]),
            **{c: np.array([0.1, 0.2]) for c in ESTIMATE_COLUMNS[1:-1]},
            "condition": np.array(["unknown", "wet"], dtype=object),
        }
    )
    for suffix in (".csv", ".parquet"):
        back = read_recording(write_recording(tmp_path / f"e{suffix}", est), required=ESTIMATE_COLUMNS)
        assert list(back["condition"]) == ["unknown", "wet"]
        assert back.equals(est)


def test_unknown_format(tmp_path):
    with pytest.raises(RecordingError, match="unknown format '.xlsx'"):
        read_recording(tmp_path / "r.xlsx")
    with pytest.raises(RecordingError, match="no such file"):
        read_recording(tmp_path / "nope.csv")
