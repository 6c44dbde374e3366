"""Arrays borrowed without reference counting (adhesion.borrowed): the same memory, written and
read through as the counted arrays are, and a multi-rate filter's block holding its samples."""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numba import njit

from adhesion.borrowed import borrowed
from adhesion.estimators import EstimatorSettings, KalmanEstimator, loops
from adhesion.estimators.filters import measurement_variances
from adhesion.estimators.replay import check_recording_fits, encoder_speed_variance, measurement_matrix
from adhesion.scenario import load_scenario
from adhesion.simulate import simulate


class _Pair(NamedTuple):
    rows: np.ndarray  # 2-D, the first member: the one whose stores an inlined borrow lost
    total: np.ndarray


@njit(error_model="numpy")
def _copy_rows(src, pair, scale):
    src, pair, scale = borrowed((src, pair, scale))
    for k in range(src.shape[0]):
        for c in range(src.shape[1]):
            pair.rows[k, c] = scale * src[k, c]
            pair.total[0] += pair.rows[k, c]  # read back in the same loop
    return pair.total[0]


def test_writes_through_borrowed_arrays_land_in_the_callers_arrays():
    src = np.arange(12.0).reshape(4, 3)
    pair = _Pair(np.full((4, 3), -7.0), np.zeros(1))
    total = _copy_rows(src, pair, 2.0)
    assert np.array_equal(pair.rows, 2.0 * src)
    assert total == pair.total[0] == 2.0 * src.sum()
    # and in Python (a kernel's py_func) it is the argument itself
    tree = (src, pair)
    assert borrowed(tree) is tree


def test_a_multi_rate_filters_block_holds_the_samples_since_its_last_step():
    """At 2 kHz over 10 kHz samples the filter steps at samples 0 and 5; the samples 6 and 7
    wait in its block for the next step (loops.run_batch), and the clock counts them."""
    sc = load_scenario("ch5_water", {"duration": 0.01, "load": {"case": 3}})
    rec = simulate(sc)
    settings = EstimatorSettings(filter_rate=2000.0)
    counts = check_recording_fits(rec, settings)
    est = KalmanEstimator(sc.rig, settings, sample_period=1e-4)
    z = measurement_matrix(rec, sc.rig, counts)
    u = np.column_stack([rec["u_alpha"], rec["u_beta"]]).astype(float)
    r = measurement_variances(sc.rig, settings, rec.columns, len(rec), encoder_speed_variance(rec["omega_roller"]))
    t = np.asarray(rec["t"], float)
    est.initialise(z[0], counts=counts)
    est.block.z.fill(-7.0)
    est.block.t.fill(-7.0)
    est.run(z[:8], r[:8], u[:8], t[:8], continuing=False)
    assert est.clock[loops.CLOCK_COUNT] == 2
    assert np.array_equal(est.block.z[:2], z[6:8], equal_nan=True)
    assert np.array_equal(est.block.t[:2], t[6:8])
