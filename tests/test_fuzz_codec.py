"""Fuzzing the KST codec (kstpy.protocol) in both directions with adversarial text.

Every parser is fed arbitrary and hostile text; the property is the same for each: the input
either parses to the values Java's ``Double.parseDouble`` would give (the real server's and
the clients' reading, docs/kst-protocol.md "Numbers"), or it raises
:class:`~kstpy.errors.KstProtocolError`; no other exception escapes. The oracle,
:func:`java_parse_double`, is written from the grammar of ``Double.valueOf`` (ASCII digits,
``String.trim`` of every character up to U+0020, ``NaN``, ``Infinity``, a ``fFdD`` suffix;
hexadecimal floating-point text is left out, as kstpy documents).

Each property runs derandomised (the same cases every run) with ``FAST`` examples in the
default suite and ``SOAK`` examples in the slow suite (``pytest -m slow``).
"""

from __future__ import annotations

import math
import re
from collections.abc import Callable

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from kstpy import protocol
from kstpy.errors import KstProtocolError
from kstpy.protocol import LineSplitter, LineTooLongError

FAST = 400
"""Examples per property in the default suite."""
SOAK = 20_000
"""Examples per property in the slow suite."""
EXAMPLES = [FAST, pytest.param(SOAK, marks=pytest.mark.slow)]

_JAVA_TRIM = "".join(chr(c) for c in range(0x21))
"""What Java's ``String.trim`` removes: every character up to and including the space."""
_JAVA_NUMBER = re.compile(
    r"[+-]?(?:NaN|Infinity|(?:[0-9]+\.?[0-9]*|\.[0-9]+)(?:[eE][+-]?[0-9]+)?[fFdD]?)", re.ASCII
)


def java_parse_double(token: str) -> float | None:
    """What ``Double.parseDouble(token)`` returns, or None where it throws (hex floats aside)."""
    core = token.strip(_JAVA_TRIM)
    if not _JAVA_NUMBER.fullmatch(core):
        return None
    return float(core[:-1] if core[-1] in "fFdD" else core)


def same(a: float, b: float) -> bool:
    """Equal as doubles: NaN equals NaN, and 0.0 and -0.0 differ."""
    if math.isnan(a) or math.isnan(b):
        return math.isnan(a) and math.isnan(b)
    return a == b and math.copysign(1.0, a) == math.copysign(1.0, b)


def run_property(examples: int, test: Callable[..., None], *strategies: st.SearchStrategy) -> None:
    """Run ``test`` as a derandomised hypothesis property with ``examples`` cases."""
    settings(
        max_examples=examples,
        derandomize=True,
        database=None,
        deadline=None,
        suppress_health_check=[HealthCheck.too_slow],
    )(given(*strategies)(test))()


# --- strategies --------------------------------------------------------------------------------

_NUMBERISH = [
    *"0123456789+-.eEdDfFxXpP_,; \t\r\n\x00\x01\x1c\x7f",
    "NaN",
    "nan",
    "Infinity",
    "inf",
    "infinity",
    "1e400",
    "-1e-400",
    "9" * 400,
    "0x1p3",
    "1,5",
]
"""Pieces a hostile or broken peer puts where a number belongs."""

ascii_text = st.text(alphabet=st.characters(max_codepoint=0x7F), max_size=60)
number_like = st.lists(st.sampled_from(_NUMBERISH), max_size=12).map("".join)
java_numbers = st.from_regex(_JAVA_NUMBER, fullmatch=True)
padding = st.text(alphabet=" \t", max_size=3)
hostile_ascii = st.one_of(ascii_text, number_like, java_numbers)
wires = st.sampled_from([c.wire for c in protocol.COMMANDS])


@st.composite
def request_lines(draw: st.DrawFn) -> str:
    """A request line: a command name (or a near miss) followed by hostile tokens."""
    name = draw(st.one_of(wires, wires.map(lambda w: w[:-1] or w), ascii_text))
    tokens = draw(st.lists(st.one_of(hostile_ascii, java_numbers), max_size=24))
    separators = draw(st.lists(st.sampled_from(["_", "__", "", " _"]), min_size=len(tokens)))
    return name + "".join(t + s for t, s in zip(tokens, separators, strict=False))


@st.composite
def reply_lines(draw: st.DrawFn) -> str:
    """A reply line: well-formed numbers, Java words, or hostile tokens, ``_``-separated."""
    tokens = draw(
        st.lists(
            st.one_of(
                st.floats().map(protocol.format_number),
                java_numbers,
                hostile_ascii,
            ),
            max_size=9,
        )
    )
    return "_".join(tokens) + draw(st.sampled_from(["_", "", "__", " "]))


# --- numbers ------------------------------------------------------------------------------------


def check_parse_number(token: str) -> None:
    expected = java_parse_double(token)
    try:
        value = protocol.parse_number(token)
    except KstProtocolError:
        assert expected is None, f"{token!r} refused; Java reads {expected!r}"
        return
    assert expected is not None, f"{token!r} parsed to {value!r}; Java refuses it"
    assert same(value, expected), (token, value, expected)


@pytest.mark.parametrize("examples", EXAMPLES)
def test_parse_number_reads_any_text_as_java_or_refuses_it(examples: int) -> None:
    run_property(examples, check_parse_number, st.one_of(hostile_ascii, java_numbers, st.text()))


@pytest.mark.parametrize("examples", EXAMPLES)
def test_every_java_number_parses_to_its_value(examples: int) -> None:
    def check(token: str, left: str, right: str) -> None:
        expected = java_parse_double(token)
        assert expected is not None
        assert same(protocol.parse_number(left + token + right), expected)

    run_property(examples, check, java_numbers, padding, padding)


@pytest.mark.parametrize(
    "token",
    ["\u0661\u0662", "\uff11", "\xa00.5", "\x850.5", "0.5\u2003"],
    ids=["arabic-indic-12", "fullwidth-1", "nbsp-prefix", "nel-prefix", "em-space-suffix"],
)
def test_non_ascii_digits_and_spaces_are_refused_as_java_does(token: str) -> None:
    """Found by this fuzzing: they used to be read as numbers (fixed in kstpy d6d928c)."""
    with pytest.raises(KstProtocolError):
        protocol.parse_number(token)


@pytest.mark.parametrize("examples", EXAMPLES)
def test_formatted_numbers_are_java_text_and_parse_back_bit_for_bit(examples: int) -> None:
    java_text = re.compile(r"-?(?:NaN|Infinity|[0-9]+\.[0-9]+|[1-9]\.[0-9]+E-?[1-9][0-9]*)")

    def check(x: float) -> None:
        text = protocol.format_number(x)
        assert java_text.fullmatch(text), text
        plain = "E" not in text and math.isfinite(x) and x != 0.0
        assert plain == (1e-3 <= abs(x) < 1e7), text
        assert same(protocol.parse_number(text), x)

    run_property(examples, check, st.floats())


# --- replies ------------------------------------------------------------------------------------


def check_parse_values(line: str, count: int) -> None:
    try:
        values = protocol.parse_values(line, count)
    except KstProtocolError:
        return
    tokens = [t for t in line.split("_") if t.strip() != ""]
    assert len(values) == len(tokens) == count, (line, values)
    for token, value in zip(tokens, values, strict=True):
        expected = java_parse_double(token)
        assert expected is not None, f"{token!r} in {line!r} read as {value!r}"
        assert same(value, expected), (token, value, expected)


@pytest.mark.parametrize("examples", EXAMPLES)
def test_parse_values_reads_a_reply_as_java_or_refuses_it(examples: int) -> None:
    run_property(
        examples,
        check_parse_values,
        st.one_of(reply_lines(), ascii_text, st.text()),
        st.sampled_from([3, 6, 7]),
    )


@pytest.mark.parametrize("examples", EXAMPLES)
def test_a_well_formed_reply_parses_to_exactly_its_values(examples: int) -> None:
    def check(values: list[float], trailing: str) -> None:
        line = protocol.format_values(values).decode("ascii").rstrip("\n")
        line = line if trailing == "_" else line.rstrip("_") + trailing
        parsed = protocol.parse_values(line, len(values))
        assert all(same(a, b) for a, b in zip(parsed, values, strict=True))

    run_property(
        examples, check, st.lists(st.floats(), min_size=1, max_size=7), st.sampled_from(["_", ""])
    )


@pytest.mark.parametrize("examples", EXAMPLES)
def test_word_and_pin_replies_are_recognised_or_refused(examples: int) -> None:
    def check(line: str) -> None:
        try:
            word = protocol.parse_word(line, ("done", "nak"))
        except KstProtocolError:
            assert line.strip() not in ("done", "nak")
        else:
            assert word == line.strip()
        try:
            pin = protocol.parse_pin(line)
        except KstProtocolError:
            assert java_parse_double(line) not in (0.0, 1.0), line
        else:
            assert java_parse_double(line) == (1.0 if pin else 0.0)

    words = st.sampled_from(["done", " done ", "nak", "Done", "done_", "1", "0", "1.0", "-0", "2"])
    run_property(examples, check, st.one_of(words, hostile_ascii))


# --- requests -----------------------------------------------------------------------------------


def check_parse_request(line: str) -> None:
    try:
        request = protocol.parse_request(line)
    except KstProtocolError:
        assert protocol.dispatch(line) is not None, line
        return
    command = protocol.dispatch(line)
    if request is None:
        assert command is None, line
        return
    assert request.command is command
    if command.n_args == 0:
        assert request.values == ()
        return
    tokens = [t for t in line[len(command.wire) :].split("_") if t != ""]
    assert len(request.values) == len(tokens)
    for token, value in zip(tokens, request.values, strict=True):
        expected = java_parse_double(token)
        assert expected is not None, f"{token!r} in {line!r} read as {value!r}"
        assert same(value, expected)


def scanned_dispatch(line: str) -> protocol.Command | None:
    """Oracle dispatch: the first command in the table's order whose name starts the line
    (or, for an exact-match name, is the line), as the Java server's if-chains test them."""
    for command in protocol.COMMANDS:
        exact = command.match is protocol.Match.EXACT
        if (line == command.wire) if exact else line.startswith(command.wire):
            return command
    return None


def strict_arguments(command: protocol.Command, line: str) -> tuple[float, ...] | str:
    """Oracle argument reading: every ``_``-separated token through ``parse_number`` (the
    refusal's message where one is refused)."""
    if command.n_args == 0:
        return ()
    try:
        tokens = line[len(command.wire) :].split("_")
        return tuple(protocol.parse_number(t) for t in tokens if t != "")
    except KstProtocolError as exc:
        return str(exc)


def same_values(a: tuple[float, ...], b: tuple[float, ...]) -> bool:
    return len(a) == len(b) and all(map(same, a, b))


@pytest.mark.parametrize("examples", EXAMPLES)
def test_dispatch_selects_the_first_command_of_the_table_that_the_line_starts_with(
    examples: int,
) -> None:
    def check(line: str) -> None:
        assert protocol.dispatch(line) is scanned_dispatch(line), line

    run_property(examples, check, st.one_of(request_lines(), wires, ascii_text, st.text()))


def test_every_name_and_its_near_misses_dispatch_as_the_table_scan_does() -> None:
    names = [c.wire for c in protocol.COMMANDS]
    lines = {
        line
        for name in names
        for line in (name, name[:-1], name + "1_", name + "_", name + "x", "x" + name, name + " ")
    }
    for line in sorted(lines):
        assert protocol.dispatch(line) is scanned_dispatch(line), line


@pytest.mark.parametrize("examples", EXAMPLES)
def test_arguments_read_exactly_as_the_strict_path_or_fail_with_its_message(
    examples: int,
) -> None:
    def check(line: str) -> None:
        command = protocol.dispatch(line)
        if command is None:
            return
        expected = strict_arguments(command, line)
        if isinstance(expected, str):
            with pytest.raises(KstProtocolError) as refused:
                protocol.parse_arguments(command, line)
            assert str(refused.value) == expected, line
            return
        values = protocol.parse_arguments(command, line)
        assert same_values(values, expected), (line, values, expected)

    floats = st.lists(st.floats(), max_size=9).map(lambda v: "_".join(map(repr, v)) + "_")
    servo = st.tuples(wires, st.one_of(floats, st.lists(hostile_ascii, max_size=9).map("_".join)))
    run_property(examples, check, st.one_of(request_lines(), servo.map("".join)))


@pytest.mark.parametrize("examples", EXAMPLES)
def test_a_reply_line_is_each_value_as_format_number_writes_it(examples: int) -> None:
    def check(values: list[float]) -> None:
        expected = "".join(f"{protocol.format_number(v)}_" for v in values) + "\n"
        assert protocol.format_values(values) == expected.encode("ascii")

    sizes = st.sampled_from([0.0, 1e-4, 9.99e-4, 1e-3, 1.0, 9999999.0, 1e7, 1e300])
    around = st.tuples(sizes, st.sampled_from([1.0, -1.0])).map(lambda p: p[0] * p[1])
    run_property(examples, check, st.lists(st.one_of(st.floats(), around), max_size=8))


@pytest.mark.parametrize("examples", EXAMPLES)
def test_parse_request_dispatches_and_reads_as_java_or_refuses(examples: int) -> None:
    run_property(examples, check_parse_request, st.one_of(request_lines(), ascii_text, st.text()))


@pytest.mark.parametrize("examples", EXAMPLES)
def test_built_requests_parse_back_to_their_command_and_values(examples: int) -> None:
    def check(wire: str, values: list[float]) -> None:
        try:
            line = protocol.build(wire, values)
        except KstProtocolError:
            command = protocol.command(wire)
            finite = all(map(math.isfinite, values))
            count_ok = (
                len(values) == command.n_args
                if command.n_args is not None
                else len(values) % 3 == 0 and len(values) <= 21
            )
            assert not (finite and count_ok), (wire, values)
            return
        assert line.endswith(b"\n")
        assert b"\n" not in line[:-1]
        assert b"\r" not in line
        assert len(line) <= protocol.MAX_LINE_BYTES
        text = protocol.decode_line(line[:-1])
        request = protocol.parse_request(text)
        assert request is not None
        assert request.command is protocol.command(wire)
        if request.command.n_args != 0:
            assert request.values == tuple(float(v) + 0.0 for v in values)

    run_property(examples, check, wires, st.lists(st.floats(), max_size=22))


# --- framing ------------------------------------------------------------------------------------


def segments(data: bytes) -> tuple[list[bytes], bytes]:
    """Oracle framing: the non-empty segments ended by LF or CR, and the unterminated tail."""
    pieces = re.split(rb"[\r\n]", data)
    return [p for p in pieces[:-1] if p], pieces[-1]


@st.composite
def chunked_streams(draw: st.DrawFn) -> tuple[bytes, list[bytes], int]:
    """A byte stream of lines (some over-long), CR/LF/CRLF ends and binary, cut into chunks."""
    limit = draw(st.integers(4, 64))
    parts = draw(
        st.lists(
            st.one_of(
                st.binary(max_size=2 * limit),
                st.sampled_from([b"\n", b"\r", b"\r\n", b"\n\n"]),
                st.integers(limit - 1, limit + 2).map(lambda n: b"x" * n + b"\n"),
            ),
            max_size=20,
        )
    )
    data = b"".join(parts)
    cuts = sorted(draw(st.lists(st.integers(0, len(data)), max_size=10)))
    chunks = [data[a:b] for a, b in zip([0, *cuts], [*cuts, len(data)], strict=True)]
    return data, chunks, limit


@pytest.mark.parametrize("examples", EXAMPLES)
def test_the_server_splitter_keeps_every_short_line_drops_long_ones_and_stays_bounded(
    examples: int,
) -> None:
    def check(stream: tuple[bytes, list[bytes], int]) -> None:
        data, chunks, limit = stream
        splitter = LineSplitter(limit, discard_long=True)
        lines: list[bytes] = []
        for chunk in chunks:
            lines += splitter.feed(chunk)
            assert len(splitter._buffer) <= limit  # memory stays bounded whatever arrives
        complete, tail = segments(data)
        assert lines == [s for s in complete if len(s) <= limit]
        assert splitter.dropped == sum(len(s) > limit for s in [*complete, tail])

    run_property(examples, check, chunked_streams())


@pytest.mark.parametrize("examples", EXAMPLES)
def test_the_client_splitter_returns_the_same_lines_or_raises_on_a_long_one(
    examples: int,
) -> None:
    def check(stream: tuple[bytes, list[bytes], int]) -> None:
        data, chunks, limit = stream
        splitter = LineSplitter(limit)
        lines: list[bytes] = []
        complete, tail = segments(data)
        try:
            for chunk in chunks:
                lines += splitter.feed(chunk)
        except LineTooLongError:
            assert any(len(s) > limit for s in [*complete, tail])
            long_lines = [i for i, s in enumerate(complete) if len(s) > limit]
            assert lines == complete[: len(lines)]
            assert len(lines) <= (long_lines[0] if long_lines else len(complete))
            return
        assert lines == complete
        assert all(len(s) <= limit for s in [*complete, tail])

    run_property(examples, check, chunked_streams())


@pytest.mark.parametrize("examples", EXAMPLES)
def test_decode_line_returns_ascii_text_or_refuses(examples: int) -> None:
    def check(raw: bytes) -> None:
        try:
            text = protocol.decode_line(raw)
        except KstProtocolError:
            assert any(b > 0x7F for b in raw)
        else:
            assert text.encode("ascii") == raw

    run_property(examples, check, st.binary(max_size=80))
