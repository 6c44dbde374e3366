"""The bus codec: round trips, and bad payloads refused with a reason (hypothesis)."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from adhesion.scenario import load_scenario
from adhesion.simulate import Simulator
from services import bus
from services.bus import (
    HEADER,
    SAMPLE_COLUMNS,
    CodecError,
    SequenceTracker,
    decode_message,
    decode_samples,
    encode_message,
    encode_samples,
    key,
    parse_key,
)


def sim_batch(n=100):
    return Simulator(load_scenario("ch5_water", {"duration": 0.05})).step(n)


def test_a_simulator_batch_round_trips_exactly():
    batch = sim_batch()
    payload = encode_samples(batch, sequence=41)
    out = decode_samples(payload)
    assert out.sequence == 41 and out.rows == 100
    for name in SAMPLE_COLUMNS:
        if name in batch:
            assert np.array_equal(out.columns[name], batch[name], equal_nan=True), name
            assert out.columns[name].dtype == (np.int64 if name.endswith("_count") else np.float64)
    # compact: 8 bytes a value, a 24-byte header and 2 bytes a column id
    n_cols = len(out.columns)
    assert len(payload) == HEADER.size + 2 * n_cols + 8 * 100 * n_cols


def test_batches_that_queued_up_join_in_one_copy_as_column_by_column():
    """bus.joined_columns, as the estimator joins an axle's queued batches: the same values and
    types (the counts int64) as joining each column, and the same for batches built by hand."""
    sim = Simulator(load_scenario("ch5_water", {"duration": 0.05}))
    batches = [decode_samples(encode_samples(sim.step(n), sequence=k)) for k, n in enumerate((100, 37, 100))]
    assert all(b.block is not None for b in batches) and "roller_count" in batches[0].columns
    joined = bus.joined_columns(batches)
    assert list(joined) == list(batches[0].columns)
    for name, col in joined.items():
        expected = np.concatenate([b.columns[name] for b in batches])
        assert col.dtype == expected.dtype and np.array_equal(col, expected, equal_nan=True), name
    assert np.all(np.diff(joined["t"]) > 0) and len(joined["t"]) == 237
    by_hand = [bus.SampleBatch(b.sequence, dict(b.columns)) for b in batches]  # no block: column by column
    for name, col in bus.joined_columns(by_hand).items():
        assert col.dtype == joined[name].dtype and np.array_equal(col, joined[name], equal_nan=True), name
    # a sender that orders its columns otherwise in one batch, and a batch with a column replaced
    # since it was decoded: joined by name, never by the blocks' rows
    payload = bytearray(encode_samples(sim.step(100), sequence=3))
    n_cols, rows = len(batches[0].columns), 100
    ids = np.frombuffer(payload, "<u2", n_cols, HEADER.size).copy()
    values = np.frombuffer(payload, "<f8", n_cols * rows, HEADER.size + 2 * n_cols).reshape(n_cols, rows)
    payload[HEADER.size : HEADER.size + 2 * n_cols] = ids[::-1].tobytes()
    payload[HEADER.size + 2 * n_cols :] = values[::-1].tobytes()
    reordered = decode_samples(bytes(payload))
    assert list(reordered.columns) == list(batches[0].columns)[::-1]
    replaced = decode_samples(encode_samples(sim.step(100), sequence=4))
    replaced.columns["i_alpha"] = replaced.columns["i_alpha"] + 1.0
    for odd in (reordered, replaced):
        mixed = bus.joined_columns([batches[0], odd])
        for name, col in mixed.items():
            expected = np.concatenate([batches[0].columns[name], odd.columns[name]])
            assert col.dtype == expected.dtype and np.array_equal(col, expected, equal_nan=True), name


@settings(max_examples=200, deadline=None)
@given(
    rows=st.integers(0, 300),
    cols=st.sets(st.sampled_from(SAMPLE_COLUMNS[1:]), max_size=8),
    seq=st.integers(0, 2**64 - 1),
    data=st.data(),
)
def test_round_trip_of_any_batch(rows, cols, seq, data):
    columns = {"t": np.arange(rows) * 1e-4}
    for c in cols:
        if c.endswith("_count"):
            columns[c] = np.array(data.draw(st.lists(st.integers(-(2**62), 2**62), min_size=rows, max_size=rows)))
        else:
            columns[c] = np.array(data.draw(st.lists(st.floats(allow_nan=True), min_size=rows, max_size=rows)))
    out = decode_samples(encode_samples(columns, seq))
    assert out.sequence == seq and set(out.columns) == set(columns)
    blanked = 0
    for c, v in columns.items():
        # a value that is no reading (infinite, or beyond 1e12) arrives as missing (NaN), and is counted
        no_reading = (
            (np.abs(v) > 1e12) & ~(np.isinf(v) if c.endswith("torque_limit") else False) if v.dtype.kind == "f" else 0
        )
        if c != "t" and v.dtype.kind == "f":
            blanked += int(np.count_nonzero(no_reading))
            v = np.where(no_reading, np.nan, v)
        assert np.array_equal(out.columns[c], v, equal_nan=True)
    assert out.blanked == blanked


@settings(max_examples=300, deadline=None)
@given(cut=st.integers(0, 2000))
def test_truncated_batches_are_refused(cut):
    payload = encode_samples(sim_batch(20), 1)
    if cut >= len(payload):
        return
    with pytest.raises(CodecError):
        decode_samples(payload[:cut])


@settings(max_examples=500, deadline=None)
@given(st.binary(max_size=400))
def test_random_bytes_are_refused_never_crash(blob):
    try:
        decode_samples(blob)
    except CodecError:
        pass
    try:
        decode_message(blob)
    except CodecError:
        pass


def test_wrong_version_oversized_and_unknown_columns():
    payload = bytearray(encode_samples(sim_batch(5), 3))
    payload[4] = 2
    with pytest.raises(CodecError, match="version 2: this receiver reads version 1"):
        decode_samples(bytes(payload))
    huge = bytearray(encode_samples({"t": np.zeros(1)}, 0))
    huge[16:20] = (2_000_000).to_bytes(4, "little")
    with pytest.raises(CodecError, match="over the limit"):
        decode_samples(bytes(huge))
    bad = bytearray(encode_samples({"t": np.zeros(2), "i_alpha": np.zeros(2)}, 0))
    bad[HEADER.size + 2] = 250  # the second column's id
    with pytest.raises(CodecError, match="unknown column id 250"):
        decode_samples(bytes(bad))
    with pytest.raises(CodecError, match="needs the column 't'"):
        encode_samples({"i_alpha": np.zeros(3)}, 0)


def test_sequence_tracker_counts_gaps_duplicates_and_reordering():
    tr = SequenceTracker()
    accepted = [tr.accept(s) for s in (0, 1, 2, 5, 5, 6, 4, 7)]
    assert accepted == [True, True, True, True, False, True, False, True]
    assert tr.received == 6 and tr.duplicates == 1 and tr.out_of_order == 1
    assert tr.lost == 1  # 3 never came; 4 came late


def test_messages_round_trip_and_never_carry_nan():
    payload = encode_message(
        "estimate", "train-1", "axle1", 7, t=1.5, mu0=0.08, mu0_low=0.05, mu0_high=math.inf, mu=math.nan,
        creepage=0.01, creep_force=20.0, t_e=1.0, t_load=5.0, omega_roller=10.0, condition="at_least_low",
    )  # fmt: skip
    assert b"NaN" not in payload and b"Infinity" not in payload
    body = decode_message(payload, "estimate")
    assert body["mu0"] == 0.08 and body["mu0_high"] is None and body["mu"] is None
    assert body["mu0_low"] == 0.05 and body["condition"] == "at_least_low"
    # what the condition claims, and the adhesion available at the slip with its sigma
    payload = encode_message(
        "estimate", "train-1", "axle1", 8, t=1.6, mu0=0.06, log_mu0_std=0.3, mu=0.04, mu_std=0.004, creepage=0.3,
        creep_force=12.0, t_e=1.0, t_load=5.0, omega_roller=10.0, condition="low", certainty="uncertain",
        inconsistent=False,
    )  # fmt: skip
    body = decode_message(payload, "estimate")
    assert (body["certainty"], body["mu_std"], body["inconsistent"]) == ("uncertain", 0.004, False)
    cmd = decode_message(
        encode_message("command", "v", "a", 1, t=0.1, torque_limit=2.5, status="estimate", issuer="estimator-1")
    )
    assert cmd["torque_limit"] == 2.5


@pytest.mark.parametrize(
    "payload, message",
    [
        (b'{"v":2,"kind":"alarm"}', "version 2"),
        (b'{"v":1,"kind":"gossip","vehicle":"a","axle":"b","seq":1}', "kind 'gossip'"),
        (b'{"v":1,"kind":"alarm","vehicle":"a","axle":"b","seq":1,"t":1,"event":"onset"}', "missing field 'condition'"),
        (b'{"v":1,"kind":"alarm","vehicle":"a/b","axle":"b","seq":1}', "'vehicle' missing or not a name"),
        (
            b'{"v":1,"kind":"command","vehicle":"a","axle":"b","seq":1,"t":1,"torque_limit":-1,"status":"x",'
            b'"issuer":"e"}',
            r"'torque_limit' = -1 is outside \[0, 1e\+06\]",
        ),
        (
            b'{"v":1,"kind":"alarm","vehicle":"a","axle":"b","seq":1,"t":1,"event":"onset","condition":"low",'
            b'"certainty":"sure"}',
            "certainty 'sure' is not one of definite, uncertain, unknown",
        ),
        (
            b'{"v":1,"kind":"status","vehicle":"a","axle":"b","seq":1,"t":1,"state":"estimating","filter_rate":-2000}',
            r"'filter_rate' = -2000 is outside \[0, 1e\+06\]",
        ),
        (
            b'{"v":1,"kind":"status","vehicle":"a","axle":"b","seq":1,"t":1,"state":"estimating","estimate_rate":1e9}',
            r"'estimate_rate' = 1e\+09 is outside \[0, 1e\+06\]",
        ),
        (b"\xff\xfe", "not UTF-8 JSON"),
        (b"[1,2]", "not a JSON object"),
    ],
)
def test_bad_messages_name_the_problem(payload, message):
    with pytest.raises(CodecError, match=message):
        decode_message(payload)


def test_keys():
    assert key("train-7", "axle2", "samples") == "adhesion/train-7/axle2/samples"
    assert parse_key("adhesion/train-7/axle2/command") == ("train-7", "axle2", "command")
    for bad in ("a*", "a/b", "a$b", ""):
        with pytest.raises(CodecError):
            key(bad, "axle1", "samples")
    with pytest.raises(CodecError, match="kind 'torque'"):
        key("v", "a", "torque")
    with pytest.raises(CodecError):
        parse_key("adhesion/v/a")


# --- the wire format, golden: a reorder or a renumbering of the column ids cannot pass silently ----

GOLDEN_COLUMN_IDS = {
    "t": 0, "i_alpha": 1, "i_beta": 2, "u_alpha": 3, "u_beta": 4, "omega_motor": 5, "omega_roller": 6,
    "omega_wheel": 7, "t_load": 8, "roller_count": 9, "wheel_count": 10, "t_e_command": 11, "true_mu0": 12,
    "true_mu": 13, "true_creepage": 14, "true_creep_force": 15, "true_t_e": 16, "true_t_load": 17,
    "true_omega_roller": 18, "torque_limit": 19,
    # a vehicle's, appended (docs/VEHICLE.md)
    "t_e_drive": 20, "gps_speed": 21, "gps_position": 22, "radar_speed": 23, "acceleration": 24, "effort": 25,
    "true_speed": 26, "true_position": 27,
    **{f"axle{k}_{name}": 28 + 13 * (k - 1) + j for k in range(1, 5) for j, name in enumerate((
        "i_alpha", "i_beta", "u_alpha", "u_beta", "omega_motor", "t_e_command", "t_e_drive", "torque_limit",
        "true_mu0", "true_mu", "true_creepage", "true_creep_force", "true_normal_force"))},
}  # fmt: skip
# t = [0, 1e-4], i_alpha = [1.5, -2], roller_count = [3, 4], sequence 7, written out by hand from
# the layout in services/bus/__init__.py: magic, version 1, flags 0, seq, rows, columns, ids, data
GOLDEN_BATCH = bytes.fromhex(
    "41444853" "0100" "0000" "0700000000000000" "02000000" "0300" "0000"
    "0000" "0100" "0900"
    "0000000000000000" "2d431cebe2361a3f"
    "000000000000f83f" "00000000000000c0"
    "0300000000000000" "0400000000000000"
)  # fmt: skip


def test_sample_column_ids_are_the_published_ones():
    assert bus.COLUMN_ID == GOLDEN_COLUMN_IDS
    assert bus.INTEGER_COLUMNS == {"roller_count", "wheel_count"}


def test_sample_batch_bytes_are_the_published_layout():
    cols = {"t": np.array([0.0, 1e-4]), "i_alpha": np.array([1.5, -2.0]), "roller_count": np.array([3, 4])}
    assert bus.encode_samples(cols, 7) == GOLDEN_BATCH
    back = bus.decode_samples(GOLDEN_BATCH)
    assert back.sequence == 7 and back.columns["roller_count"].dtype == np.int64
    assert back.columns["i_alpha"].tolist() == [1.5, -2.0]


def test_message_fields_are_the_published_ones():
    assert bus.encode_message(
        "command", "rig", "axle1", 5, t=0.25, torque_limit=3.5, status="estimate", issuer="estimator"
    ) == (
        b'{"v":1,"kind":"command","vehicle":"rig","axle":"axle1","seq":5,"t":0.25,"torque_limit":3.5,'
        b'"status":"estimate","issuer":"estimator"}'
    )
    assert {k: tuple(v) for k, v in bus.MESSAGE_FIELDS.items()} == {
        "estimate": ("t", "mu0", "mu", "creepage", "creep_force", "t_e", "t_load", "omega_roller", "condition"),
        "command": ("t", "torque_limit", "status", "issuer"),
        "alarm": ("t", "event", "condition"),
        "status": ("t", "state"),
        "event": ("t", "event", "detail"),
    }


def test_one_forged_sequence_number_cannot_blind_an_axle():
    """A lone jump is held out and the real source goes on in its epoch; a stream of jumps
    begins no epoch; a source that really restarted its numbers is followed after
    EPOCH_EVIDENCE batches in a row, and epochs begin EPOCH_SPACING batches apart at most."""
    from services.bus.sequence import EPOCH_EVIDENCE, EPOCH_SPACING, SequenceTracker

    tr = SequenceTracker()
    assert all(tr.accept(s) for s in range(EPOCH_SPACING))
    assert not tr.accept(2**64 - 1) and tr.jumped and not tr.new_epoch  # the forger's number: held out
    assert tr.accept(EPOCH_SPACING) and not tr.new_epoch  # the real source's next batch: its own epoch
    for k in range(50):  # a stream of jumps (random, never in a row): no epoch, every one held out
        assert not tr.accept(2**63 + 7919 * k * k)
    assert all(tr.accept(s) for s in range(EPOCH_SPACING + 1, 2 * EPOCH_SPACING))
    assert (tr.epochs, tr.jumps, tr.held_out, tr.out_of_order, tr.lost) == (0, 51, 51, 0, 0)
    # a real restart far from the last number: EPOCH_EVIDENCE batches in a row begin an epoch
    restart = 10**9
    taken = [tr.accept(restart + k) for k in range(EPOCH_EVIDENCE + 2)]
    assert taken == [False] * (EPOCH_EVIDENCE - 1) + [True] * 3 and tr.epochs == 1
    # right after it, another run in a row is held out until the epoch has EPOCH_SPACING batches
    again = 2 * restart
    assert not any(tr.accept(again + k) for k in range(EPOCH_EVIDENCE + 5))
    assert tr.epochs == 1


@pytest.mark.parametrize("times_only", [False, True])
def test_sample_times_and_values_are_checked(times_only):
    """Times are checked alike where a batch is only counted (times_only: a parked axle's)."""
    t = np.arange(5) * 1e-4
    values = {"i_alpha": np.zeros(2), "omega_motor": np.ones(2)}
    with pytest.raises(CodecError, match="do not increase"):
        decode_samples(encode_samples({"t": t[::-1].copy()}, 0), times_only)
    with pytest.raises(CodecError, match="not finite"):
        decode_samples(encode_samples({**values, "t": np.array([0.0, np.nan])}, 0), times_only)
    with pytest.raises(CodecError, match="spanning 3 s"):
        decode_samples(encode_samples({**values, "t": np.array([0.0, 3.0])}, 0), times_only)
    with pytest.raises(CodecError, match="of 2 rows x [0-9] columns needs [0-9]+ bytes"):
        decode_samples(encode_samples({**values, "t": np.array([0.0, 1e-4])}, 0)[:-3], times_only)
    # a sender that puts t second: read from its place among the columns
    from services.bus.samples import COLUMN_ID, HEADER, MAGIC, VERSION

    ids = np.array([COLUMN_ID["i_alpha"], COLUMN_ID["t"], COLUMN_ID["omega_motor"]], dtype="<u2")
    payload = (
        HEADER.pack(MAGIC, VERSION, 0, 7, 5, 3, 0)
        + ids.tobytes()
        + np.concatenate([t + 5.0, t, t - 1.0]).astype("<f8").tobytes()
    )
    full, counted = decode_samples(payload), decode_samples(payload, times_only=True)
    assert np.array_equal(full.columns["t"], t) and np.array_equal(full.columns["i_alpha"], t + 5.0)
    assert counted.sequence == 7 and counted.rows == 5 and list(counted.columns) == ["t"]
    assert np.array_equal(counted.columns["t"], t)
    with pytest.raises(CodecError, match="over the limit of 20000"):
        encode_samples({"t": np.arange(20_001) * 1e-6}, 0)
    batch = decode_samples(encode_samples({"t": t, "i_alpha": np.array([1.0, np.inf, np.nan, 1e300, 2.0])}, 0))
    assert batch.blanked == 2  # inf and 1e300 are no readings: missing, as NaN is
    assert np.isnan(batch.columns["i_alpha"][[1, 2, 3]]).all() and batch.columns["i_alpha"][4] == 2.0


def test_batches_published_before_anyone_took_them_are_counted():
    from services.bus.sequence import SequenceTracker

    tr = SequenceTracker()
    assert tr.accept(1788) and tr.lost == 1788  # a receiver that started late says what it missed
    assert tr.accept(1789) and tr.lost == 1788


def test_the_codec_knows_the_words_the_classifier_says():
    from adhesion.detect import CONDITIONS

    assert bus.CONDITIONS == CONDITIONS
