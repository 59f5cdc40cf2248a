"""The sans-I/O codec against reply and request strings of the KST wire protocol.

The strings are the ones docs/kst-protocol.md describes ("Framing", "Numbers", "Replies") and the
ones the public clients send.
"""

from __future__ import annotations

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from kstpy import protocol
from kstpy.errors import KstProtocolError
from kstpy.protocol import (
    COMMANDS,
    LineSplitter,
    LineTooLongError,
    build,
    build_precise_hand_guiding,
    dispatch,
    format_number,
    parse_number,
    parse_pin,
    parse_request,
    parse_values,
    parse_word,
)

JOINT_REPLY = "0.0_0.3490658503988659_0.0_-1.2217304763960306_0.0_1.5707963267948966_0.0_"


# --- numbers ------------------------------------------------------------------------


def test_joint_reply_parses_to_seven_radians() -> None:
    assert parse_values(JOINT_REPLY, 7) == (
        0.0,
        0.3490658503988659,
        0.0,
        -1.2217304763960306,
        0.0,
        1.5707963267948966,
        0.0,
    )


def test_reply_without_trailing_separator_parses() -> None:
    assert parse_values("1.5_2.5_3.5", 3) == (1.5, 2.5, 3.5)


@pytest.mark.parametrize(
    ("text", "value"),
    [("1.0E-4", 1.0e-4), ("-3.2E-5", -3.2e-5), ("1e-05", 1e-5), ("1.2345E7", 1.2345e7)],
)
def test_java_exponent_forms_parse(text: str, value: float) -> None:
    assert parse_number(text) == value


def test_negative_zero_keeps_its_sign() -> None:
    assert math.copysign(1.0, parse_number("-0.0")) == -1.0


def test_nan_and_infinities_parse_as_java_prints_them() -> None:
    assert math.isnan(parse_number("NaN"))
    assert parse_number("Infinity") == math.inf
    assert parse_number("-Infinity") == -math.inf


@pytest.mark.parametrize("text", ["0,5", "", "inf", "nan", "1.0.0", "0x1p3", "1_0", "--1"])
def test_non_java_numbers_are_refused(text: str) -> None:
    with pytest.raises(KstProtocolError):
        parse_number(text)


def test_comma_decimal_in_a_reply_is_refused() -> None:
    with pytest.raises(KstProtocolError):
        parse_values("0,5_0,25_1,0_", 3)


def test_reply_with_the_wrong_count_is_refused() -> None:
    with pytest.raises(KstProtocolError, match="expected 7 numbers, got 6"):
        parse_values("1.0_2.0_3.0_4.0_5.0_6.0_", 7)


def test_a_word_is_not_a_numeric_reply() -> None:
    with pytest.raises(KstProtocolError):
        parse_values("done", 7)


@pytest.mark.parametrize(
    ("value", "text"),
    [
        (0.5, "0.5"),
        (-1.5707963267948966, "-1.5707963267948966"),
        (120.0, "120.0"),
        (1e-4, "1.0E-4"),
        (-2.5e-7, "-2.5E-7"),
        (1.2345e7, "1.2345E7"),
        (0.0, "0.0"),
        (-0.0, "-0.0"),
        (math.nan, "NaN"),
        (math.inf, "Infinity"),
        (-math.inf, "-Infinity"),
        (0.001, "0.001"),
        (9999999.0, "9999999.0"),
    ],
)
def test_numbers_format_as_java_double_to_string(value: float, text: str) -> None:
    assert format_number(value) == text


@given(st.floats(allow_nan=False))
def test_formatted_numbers_parse_back_exactly(x: float) -> None:
    assert parse_number(format_number(x)) == x


# --- replies ------------------------------------------------------------------------


def test_words_are_recognised_with_surrounding_white_space() -> None:
    assert parse_word(" done \r", ("done", "nak")) == "done"


def test_unexpected_word_is_refused() -> None:
    with pytest.raises(KstProtocolError):
        parse_word("interrupted", ("done", "nak"))


def test_pin_reply_line_reads_as_true() -> None:
    assert parse_pin("1") is True
    assert parse_pin("0") is False


def test_pin_reply_other_than_zero_or_one_is_refused() -> None:
    with pytest.raises(KstProtocolError):
        parse_pin("2")


# --- framing ------------------------------------------------------------------------


def test_pin_double_lf_gives_one_line() -> None:
    assert LineSplitter().feed(b"1\n\n") == [b"1"]


def test_crlf_and_lone_cr_end_lines() -> None:
    assert LineSplitter().feed(b"done\r\nnak\rinterrupted\n") == [b"done", b"nak", b"interrupted"]


def test_blank_lines_are_skipped() -> None:
    assert LineSplitter().feed(b"\n\n\r\ndone\n\n") == [b"done"]


def test_a_line_split_across_chunks_is_joined() -> None:
    splitter = LineSplitter()
    assert splitter.feed(b"0.0_0.34906") == []
    assert splitter.feed(b"58503988659_") == []
    assert splitter.feed(b"\n") == [b"0.0_0.3490658503988659_"]


def test_partial_tells_whether_the_bytes_so_far_end_inside_a_line() -> None:
    splitter = LineSplitter(max_line=16, discard_long=True)
    assert not splitter.partial
    splitter.feed(b"0.0_0.3")
    assert splitter.partial
    splitter.feed(b"4_\r")
    assert not splitter.partial
    splitter.feed(b"\ndone\n1.")
    assert splitter.partial
    splitter.feed(b"0_\n")
    assert not splitter.partial
    splitter.feed(b"x" * 40)  # an over-long line being dropped is still a line in progress
    assert splitter.partial
    assert splitter.feed(b"x\ndone\n") == [b"done"]
    assert not splitter.partial


def test_coalesced_lines_are_separated() -> None:
    assert LineSplitter().feed(b"done\ndone\n1.0_2.0_3.0_\n") == [b"done", b"done", b"1.0_2.0_3.0_"]


def test_client_splitter_raises_on_an_over_long_line() -> None:
    splitter = LineSplitter(max_line=16)
    with pytest.raises(LineTooLongError):
        splitter.feed(b"x" * 17)


def test_server_splitter_drops_an_over_long_line_and_keeps_going() -> None:
    splitter = LineSplitter(max_line=16, discard_long=True)
    assert splitter.feed(b"x" * 40 + b"\ndone\n") == [b"done"]
    assert splitter.dropped == 1


# --- requests -----------------------------------------------------------------------


def test_joint_target_request_matches_the_clients_format() -> None:
    line = build("jp_", (0.0, 0.0, 0.0, -1.5708, 0.0, 1.5708, 0.0))
    assert line == b"jp_0.0_0.0_0.0_-1.5708_0.0_1.5708_0.0_\n"


def test_request_without_arguments_is_the_bare_name() -> None:
    assert build("getJointsPositions") == b"getJointsPositions\n"


def test_relative_velocity_request() -> None:
    assert build("jRelVel_", (0.1,)) == b"jRelVel_0.1_\n"


def test_requests_never_carry_negative_zero() -> None:
    assert build("jRelVel_", (-0.0,)) == b"jRelVel_0.0_\n"


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_non_finite_values_never_reach_the_wire(bad: float) -> None:
    with pytest.raises(KstProtocolError, match="non-finite"):
        build("jpJP_", (0.0, 0.0, 0.0, bad, 0.0, 0.0, 0.0))


def test_wrong_argument_count_is_refused() -> None:
    with pytest.raises(KstProtocolError, match="takes 7 numbers, got 6"):
        build("jpJP_", (0.0,) * 6)


def test_torque_conditions_are_triples() -> None:
    assert build("doPTP!inJS_", (0.0, -5.0, 5.0)) == b"doPTP!inJS_0.0_-5.0_5.0_\n"
    with pytest.raises(KstProtocolError):
        build("doPTP!inJS_", (0.0, -5.0))


def test_at_most_seven_torque_conditions() -> None:
    with pytest.raises(KstProtocolError):
        build("doPTP!inJS_", (0.0, -1.0, 1.0) * 8)


def test_impedance_start_uses_the_servers_spelling() -> None:
    line = build("startSmartImpedneceJoints_", (0.5, 0.0, 0.0, 50.0, 1000.0, 100.0, 10.0))
    assert line == b"startSmartImpedneceJoints_0.5_0.0_0.0_50.0_1000.0_100.0_10.0_\n"


def test_precise_hand_guiding_sends_the_weight_negated_and_the_com_in_metres() -> None:
    line = build_precise_hand_guiding(1, 10.0, (0.0, 0.0, 0.05))
    assert line == b"preciseHandGuiding1_-10.0_0.0_0.0_0.05_\n"


def test_request_line_round_trips_through_the_servers_parser() -> None:
    values = (0.1, -0.2, 0.3, -1.2217304763960306, 1e-4, 1.5707963267948966, -3.0)
    request = parse_request(build("jpJP_", values).decode().rstrip("\n"))
    assert request is not None
    assert request.command.wire == "jpJP_"
    assert request.values == values


# --- dispatch -----------------------------------------------------------------------


@pytest.mark.parametrize(
    ("line", "wire"),
    [
        ("jpJP_0.0_", "jpJP_"),
        ("jp_0.0_", "jp_"),
        ("jf_0.0_", "jf_"),
        ("DcSeCarEEfFrelEEF_1_", "DcSeCarEEfFrelEEF_"),
        ("doPTPinCSCircle1_", "doPTPinCSCircle1"),
        ("doPTPinCSRelBase", "doPTPinCSRelBase"),
        ("doPTPinCS", "doPTPinCS"),
        ("getPin10", "getPin10"),
        ("endSession", "end"),
        ("preciseHandGuiding1_-10_0_0_0.05", "preciseHandGuiding"),
    ],
)
def test_dispatch_finds_the_command_in_server_order(line: str, wire: str) -> None:
    cmd = dispatch(line)
    assert cmd is not None
    assert cmd.wire == wire


@pytest.mark.parametrize("line", ["", " getJointsPositions", "DcSeCarW_1_2_3_4_5_6_", "Eef_pos_"])
def test_unknown_and_near_miss_lines_dispatch_to_nothing(line: str) -> None:
    assert dispatch(line) is None


def test_every_command_with_a_values_reply_has_three_six_or_seven_values() -> None:
    counts = {c.reply_values for c in COMMANDS if c.reply is protocol.ReplyKind.VALUES}
    assert counts == {3, 6, 7}


@pytest.mark.parametrize(
    "line", ["inf_0.0_0.0_", "0.0_nan_0.0_", "0.0_0.0_infinity_", "1.0_ _2.0_"]
)
def test_python_only_number_words_are_refused_in_replies(line: str) -> None:
    with pytest.raises(KstProtocolError):
        parse_values(line, 3)


def test_java_special_values_and_suffixes_parse_in_replies() -> None:
    values = parse_values("NaN_-Infinity_1.5d_", 3)
    assert math.isnan(values[0])
    assert values[1:] == (-math.inf, 1.5)


def test_runs_of_separators_merge_as_in_java() -> None:
    assert parse_values("1.0__2.0_ 3.0 _", 3) == (1.0, 2.0, 3.0)


@given(st.lists(st.floats(allow_nan=False), min_size=7, max_size=7))
def test_numeric_replies_parse_back_exactly(values: list[float]) -> None:
    line = protocol.format_values(values).decode().rstrip("\n")
    assert parse_values(line, 7) == tuple(values)


@given(st.lists(st.floats(allow_nan=False, allow_infinity=False), min_size=7, max_size=7))
def test_requests_parse_back_exactly(values: list[float]) -> None:
    request = parse_request(build("jp_", values).decode().rstrip("\n"))
    assert request is not None
    assert request.values == tuple(0.0 if v == 0 else v for v in values)
