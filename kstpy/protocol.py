"""The KST 1.7 LTS wire protocol as data: the command table, builders and parsers.

Sans-I/O: nothing here touches a socket. The client (:mod:`kstpy.connection`,
:mod:`kstpy.robot`) builds requests and parses replies with it; the simulator's
server (:mod:`fake_robot.server`) dispatches requests and formats replies with the
same table, so every command is defined exactly once.

Wire format (docs/kst-protocol.md, "Framing", "Numbers", "Replies"):

* one ASCII command per line, LF-terminated; the server also accepts CRLF and CR;
* a request is a name prefix followed by numbers, each followed by ``_``
  (``jp_0.1_0.2_..._``); the server splits on ``_`` and merges runs of ``_``;
* a reply is ``done``, ``nak``, ``interrupted``, or numbers each followed by
  ``_``; ``getPin…`` replies end in two LFs, so a reader skips blank lines;
* numbers are Java ``Double.toString`` text on the way out of the server
  (``1.0E-4``, ``-0.0``, ``NaN``, ``Infinity``) and anything
  ``Double.parseDouble`` accepts on the way in.

Units on the wire: joint angles rad; Cartesian positions mm; orientations KUKA A,
B, C in rad (A about Z, B about Y, C about X); torques N m; forces N; joint
velocities rad/s; ``jRelVel`` a fraction for joint motions and mm/s for Cartesian
ones.
"""

from __future__ import annotations

import math
import re
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from decimal import Decimal
from enum import Enum

from kstpy.errors import KstProtocolError

MAX_LINE_BYTES = 4096
"""Longest line either side accepts; real traffic stays under 200 bytes.

See docs/kst-protocol.md, "Framing".
"""

DEFAULT_PORT = 30001


class Thread(Enum):
    """Which server thread answers a command (docs/kst-protocol.md, "Threads")."""

    READER = "R"
    """Answered at once in every state, also during motions and servo modes."""
    MAIN = "M"
    """Executed only while the server is idle; otherwise silently lost."""


class ReplyKind(Enum):
    """What the server sends back for a command."""

    NONE = "none"
    """No reply at all (``jf_``, ``DcSeCar_``, ``end``)."""
    ACK = "ack"
    """``done``."""
    ACK_OR_NAK = "ack-or-nak"
    """``done`` on success, ``nak`` when the server could not parse or execute it."""
    VALUES = "values"
    """One line of ``reply_values`` numbers, each followed by ``_``."""
    PIN = "pin"
    """``1`` followed by two LFs (the blank line is skipped by the reader)."""
    MOTION = "motion"
    """``done`` at once, then ``done`` or ``nak`` when the motion has ended."""
    CONDITIONAL_MOTION = "conditional-motion"
    """``done`` at once, then ``done``, ``interrupted`` or ``nak``."""


class Match(Enum):
    """How the server recognises a command name at the start of a line."""

    PREFIX = "prefix"
    EXACT = "exact"


class Quantity(Enum):
    """What the numbers of a ``VALUES`` reply are: their count and unit.

    The client parses a reply with :attr:`count` numbers; the simulator's server answers
    each quantity from one place (:mod:`fake_robot.session`).
    """

    JOINTS = ("measured joint angles", 7, "rad")
    EXTERNAL_TORQUES = ("external joint torques", 7, "N m")
    MEASURED_TORQUES = ("measured joint torques", 7, "N m")
    TCP_POSE = ("TCP pose in the base frame: x, y, z, A, B, C", 6, "mm, rad")
    TCP_FORCE = ("external force at the TCP, TCP frame", 3, "N")
    TCP_MOMENT = ("external moment at the TCP, TCP frame", 3, "N m")

    def __init__(self, meaning: str, count: int, unit: str) -> None:
        self.meaning = meaning
        self.count = count
        self.unit = unit


@dataclass(frozen=True)
class Command:
    """One entry of the KST 1.7 LTS command table.

    Attributes
    ----------
    wire : str
        The name as it stands at the start of the request line, including the
        ``_`` that precedes the first number where the protocol has one.
    thread : Thread
        Reader (answers in every state) or main (answers only while idle).
    n_args : int or None
        Number of numeric arguments; ``None`` for the torque-condition triples
        of ``doPTP!…`` (a multiple of three, at most seven triples) and the
        hand-guiding variants.
    arg_unit : str
        Unit of the arguments (``"rad"``, ``"mm, rad"``, ...), for documentation.
    reply : ReplyKind
        Kind of reply.
    quantity : Quantity or None
        What a ``VALUES`` reply holds, else ``None``.
    summary : str
        What the command does, in one line.
    match : Match
        Prefix or exact match.
    """

    wire: str
    thread: Thread
    n_args: int | None
    arg_unit: str
    reply: ReplyKind
    quantity: Quantity | None
    summary: str
    match: Match = Match.PREFIX

    @property
    def reply_values(self) -> int:
        """Count of numbers in a ``VALUES`` reply (3, 6 or 7), else 0."""
        return 0 if self.quantity is None else self.quantity.count

    @property
    def reply_unit(self) -> str:
        """Unit of the reply values, else ``""``."""
        return "" if self.quantity is None else self.quantity.unit

    @property
    def needs_idle(self) -> bool:
        """Whether only an idle server answers it (a main-thread command)."""
        return self.thread is Thread.MAIN

    def matches(self, line: str) -> bool:
        """Whether ``line`` selects this command (case-sensitive, from the first byte)."""
        if self.match is Match.EXACT:
            return line == self.wire
        return line.startswith(self.wire)


R, M = Thread.READER, Thread.MAIN
_NONE, _ACK, _ACKNAK, _VAL = ReplyKind.NONE, ReplyKind.ACK, ReplyKind.ACK_OR_NAK, ReplyKind.VALUES
_JOINTS = "rad"
_POSE = "mm, rad"
_Q, _EXT, _MT = Quantity.JOINTS, Quantity.EXTERNAL_TORQUES, Quantity.MEASURED_TORQUES
_TCP, _FORCE, _MOMENT = Quantity.TCP_POSE, Quantity.TCP_FORCE, Quantity.TCP_MOMENT


def _c(
    wire: str,
    thread: Thread,
    n_args: int | None,
    arg_unit: str,
    reply: ReplyKind,
    quantity: Quantity | None,
    summary: str,
    match: Match = Match.PREFIX,
) -> Command:
    return Command(wire, thread, n_args, arg_unit, reply, quantity, summary, match)


# The table, in the server's dispatch order: the reader thread's chain first
# (BackgroundTask.java:101-186), then the main thread's two chains
# (MatlabToolboxServer.java:185-474). Within a family a longer name that extends a
# shorter one comes first, as the Java code tests them.
COMMANDS: tuple[Command, ...] = (
    # --- reader thread ---
    _c("jf_", R, 7, _JOINTS, _NONE, None, "joint target, fire-and-forget"),
    _c("end", R, 0, "", _NONE, None, "end the session; the server closes the socket"),
    _c("jpExT_", R, 7, _JOINTS, _VAL, _EXT, "joint target; reply external torques"),
    _c("jpMT_", R, 7, _JOINTS, _VAL, _MT, "joint target; reply measured torques"),
    _c("jpEEfP_", R, 7, _JOINTS, _VAL, _TCP, "joint target; reply TCP pose"),
    _c("jpJP_", R, 7, _JOINTS, _VAL, _Q, "joint target; reply measured joints"),
    _c("jpEEfFrelEEF_", R, 7, _JOINTS, _VAL, _FORCE, "joint target; reply TCP force"),
    _c("jp_", R, 7, _JOINTS, _ACK, None, "joint target (PTP target and servo target)"),
    _c("velJDCExT_", R, 7, "rad/s", _VAL, _EXT, "joint velocity; reply ext. torques"),
    _c("velJDCMT_", R, 7, "rad/s", _VAL, _MT, "joint velocity; reply meas. torques"),
    _c("velJDCEEfP_", R, 7, "rad/s", _VAL, _TCP, "joint velocity; reply TCP pose"),
    _c("velJDCJP_", R, 7, "rad/s", _VAL, _Q, "joint velocity; reply joints"),
    _c("velJDC_", R, 7, "rad/s", _ACK, None, "joint velocity target"),
    _c("cArtixanPositionCirc1_", R, 6, _POSE, _ACK, None, "circle auxiliary point"),
    _c("cArtixanPositionCirc2_", R, 6, _POSE, _ACK, None, "circle end point"),
    _c("cArtixanPosition_", R, 6, _POSE, _ACK, None, "Cartesian target or displacement"),
    _c("stopDirectServoJoints", R, 0, "", _ACK, None, "stop any servo mode"),
    _c("DcSeCarExT_", R, 6, _POSE, _VAL, _EXT, "Cartesian target; reply ext. torques"),
    _c("DcSeCarMT_", R, 6, _POSE, _VAL, _MT, "Cartesian target; reply meas. torques"),
    _c("DcSeCarEEfP_", R, 6, _POSE, _VAL, _TCP, "Cartesian target; reply TCP pose"),
    _c("DcSeCarJP_", R, 6, _POSE, _VAL, _Q, "Cartesian target; reply joints"),
    _c("DcSeCarEEfFrelEEF_", R, 6, _POSE, _VAL, _FORCE, "Cartesian target; reply TCP force"),
    _c("DcSeCar_", R, 6, _POSE, _NONE, None, "Cartesian target, fire-and-forget"),
    _c("getJointsPositions", R, 0, "", _VAL, _Q, "measured joint positions"),
    _c("blueOn", R, 0, "", _ACK, None, "flange LED on (no-op on LTS)"),
    _c("blueOff", R, 0, "", _ACK, None, "flange LED off (no-op on LTS)"),
    _c("pin1on", R, 0, "", _ACK, None, "output pin 1 on (no-op on LTS)"),
    _c("pin1off", R, 0, "", _ACK, None, "output pin 1 off (no-op on LTS)"),
    _c("pin2on", R, 0, "", _ACK, None, "output pin 2 on (no-op on LTS)"),
    _c("pin2off", R, 0, "", _ACK, None, "output pin 2 off (no-op on LTS)"),
    _c("pin11on", R, 0, "", _ACK, None, "output pin 11 on (no-op on LTS)"),
    _c("pin11off", R, 0, "", _ACK, None, "output pin 11 off (no-op on LTS)"),
    _c("pin12on", R, 0, "", _ACK, None, "output pin 12 on (no-op on LTS)"),
    _c("pin12off", R, 0, "", _ACK, None, "output pin 12 off (no-op on LTS)"),
    _c("getPin10", R, 0, "", ReplyKind.PIN, None, "read input pin 10 (always 1 on LTS)"),
    _c("getPin16", R, 0, "", ReplyKind.PIN, None, "read input pin 16 (always 1 on LTS)"),
    _c("getPin13", R, 0, "", ReplyKind.PIN, None, "read input pin 13 (always 1 on LTS)"),
    _c("getPin3", R, 0, "", ReplyKind.PIN, None, "read input pin 3 (always 1 on LTS)"),
    _c("getPin4", R, 0, "", ReplyKind.PIN, None, "read input pin 4 (always 1 on LTS)"),
    # --- main thread, first chain ---
    _c("TFtrans_", M, 6, "mm, rad", _ACKNAK, None, "attach a tool: TCP offset from the flange"),
    _c("startDirectServoJoints", M, 0, "", _ACK, None, "start joint DirectServo"),
    _c("stDcEEf_", M, 0, "", _ACK, None, "start Cartesian DirectServo"),
    _c("stVelDcJoint_", M, 0, "", _ACK, None, "start joint velocity servo"),
    _c(
        "startSmartImpedneceJoints_",
        M,
        7,
        "kg, mm, N/m, N m/rad, -",
        _ACK,
        None,
        "start SmartServo with Cartesian impedance (the server's spelling)",
    ),
    _c("handGuiding", M, 0, "", _ACK, None, "hand guiding (stub on LTS: done at once)"),
    _c("preciseHandGuiding", M, None, "kg, m", _ACK, None, "precise hand guiding (LTS stub)"),
    # --- main thread, second chain ---
    _c("doPTPinJS", M, 0, "", ReplyKind.MOTION, None, "PTP to the joint target"),
    _c("doPTPinCSRelEEF", M, 0, "", ReplyKind.MOTION, None, "line relative to the TCP frame"),
    _c("doPTPinCSRelBase", M, 0, "", ReplyKind.MOTION, None, "line relative to the base"),
    _c("doPTPinCSCircle1", M, 0, "", ReplyKind.MOTION, None, "circle through Circ1 to Circ2"),
    _c("doPTPinCS", M, 0, "", ReplyKind.MOTION, None, "line to the Cartesian target"),
    _c(
        "doPTP!inJS_",
        M,
        None,
        "-, N m, N m",
        ReplyKind.CONDITIONAL_MOTION,
        None,
        "joint PTP that stops on joint torque conditions",
    ),
    _c(
        "doPTP!inCSRelBase_",
        M,
        None,
        "-, N m, N m",
        ReplyKind.CONDITIONAL_MOTION,
        None,
        "relative line with torque conditions (the real server runs an absolute line)",
    ),
    _c(
        "doPTP!inCS_",
        M,
        None,
        "-, N m, N m",
        ReplyKind.CONDITIONAL_MOTION,
        None,
        "line with torque conditions",
    ),
    _c(
        "doPTP!CSCircle1_",
        M,
        None,
        "-, N m, N m",
        ReplyKind.CONDITIONAL_MOTION,
        None,
        "circle with torque conditions (the real server runs a joint PTP)",
    ),
    _c("jRelVel_", M, 1, "fraction or mm/s", _ACKNAK, None, "relative joint / Cartesian speed"),
    _c("Torques_ext_J", M, 0, "", _VAL, _EXT, "external joint torques"),
    _c("Torques_m_J", M, 0, "", _VAL, _MT, "measured joint torques"),
    _c("Eef_pos", M, 0, "", _VAL, _TCP, "TCP pose in the base frame", Match.EXACT),
    _c("Eef_force", M, 0, "", _VAL, _FORCE, "external force at the TCP", Match.EXACT),
    _c("Eef_moment", M, 0, "", _VAL, _MOMENT, "external moment at the TCP", Match.EXACT),
)

BY_WIRE: dict[str, Command] = {c.wire: c for c in COMMANDS}
"""The table indexed by wire name."""

REAL_SERVER_MISDISPATCH: dict[str, str] = {
    "doPTP!inCSRelBase_": "doPTP!inCS_",
    "doPTP!CSCircle1_": "doPTP!inJS_",
}
"""Commands the real LTS server runs as another (docs/kst-protocol.md, "Faithful quirks")."""


def command(wire: str) -> Command:
    """Return the table entry for a wire name.

    Raises
    ------
    KeyError
        If ``wire`` is not a KST 1.7 LTS command.
    """
    return BY_WIRE[wire]


def _first_match(line: str) -> Command | None:
    """The first command of :data:`COMMANDS` that ``line`` selects (a scan of the table)."""
    for cmd in COMMANDS:
        if cmd.matches(line):
            return cmd
    return None


_BY_LINE: dict[str, Command | None] = {c.wire: _first_match(c.wire) for c in COMMANDS}
"""The command a line that is exactly a wire name selects (getters, starts, stops, motions)."""
_BY_HEAD: dict[str, Command] = {
    c.wire: c
    for c in COMMANDS
    if c.wire.find("_") == len(c.wire) - 1
    and [o for o in COMMANDS if o.wire.startswith(c.wire) or c.wire.startswith(o.wire)] == [c]
}
"""The command of a line that starts with a name ending in its only ``_`` (``jpJP_``, the
samples), when no other name is a prefix of it or extends it: then that command is the line's
only match, whatever follows."""


def dispatch(line: str) -> Command | None:
    """Find the command a request line selects, first match in the server's order.

    Returns ``None`` for blank and unknown lines, which the server ignores
    silently (docs/kst-protocol.md, "Framing"). The real server's misdispatch of
    ``doPTP!inCSRelBase_`` and ``doPTP!CSCircle1_`` is not applied here; see
    :data:`REAL_SERVER_MISDISPATCH`.

    The table's order decides; two dictionaries derived from it answer the usual lines (a bare
    name; a name up to its first ``_`` that nothing else in the table can match) with one
    lookup, and any other line is matched by a scan of :data:`COMMANDS`.
    """
    if not line:
        return None
    if line in _BY_LINE:
        return _BY_LINE[line]
    cmd = _BY_HEAD.get(line[: line.find("_") + 1])
    return _first_match(line) if cmd is None else cmd


# --- numbers -------------------------------------------------------------------

_JAVA_DOUBLE = re.compile(
    r"""[+-]?(
        NaN
      | Infinity
      | ( \d+\.?\d* | \.\d+ ) ([eE][+-]?\d+)? [fFdD]?
    )""",
    re.VERBOSE | re.ASCII,
)
_JAVA_TRIM = "".join(map(chr, range(33)))
"""What Java's ``String.trim`` removes: every character up to and including the space."""


def parse_number(token: str) -> float:
    """Parse one number as Java ``Double.parseDouble`` does.

    Accepts surrounding white space and control characters (Java's ``trim``;
    Unicode spaces and non-ASCII digits are refused, as in Java), an optional
    sign, decimal and exponent forms (``1e-05``, ``1.0E-4``, ``.5``, ``1.``),
    ``NaN``, ``Infinity`` and a type suffix (``1.5d``). A literal too large for a
    double is infinite, as in Java. Hexadecimal floating-point text is refused.

    Raises
    ------
    KstProtocolError
        For anything else, e.g. a comma decimal ``0,5``, an empty token, ``inf``.
    """
    text = token.strip(_JAVA_TRIM)
    if not _JAVA_DOUBLE.fullmatch(text):
        raise KstProtocolError(f"not a number: {token[:40]!r}")
    if text[-1] in "fFdD":
        text = text[:-1]
    return float(text)


def format_number(x: float) -> str:
    """Format a number as Java ``Double.toString`` does.

    Plain decimal with at least one fractional digit for 1e-3 <= |x| < 1e7,
    otherwise ``d.dddE<exp>``; ``0.0``, ``-0.0``, ``NaN``, ``Infinity``,
    ``-Infinity``. The digits are the shortest that round-trip (Python ``repr``).
    """
    if math.isnan(x):
        return "NaN"
    if math.isinf(x):
        return "Infinity" if x > 0 else "-Infinity"
    if x == 0.0:
        return "-0.0" if math.copysign(1.0, x) < 0 else "0.0"
    if 1e-3 <= abs(x) < 1e7:
        return repr(float(x))  # Python prints this range as plain decimal too
    _, digit_tuple, exponent = Decimal(repr(abs(float(x)))).normalize().as_tuple()
    assert isinstance(exponent, int)
    digits = "".join(map(str, digit_tuple))
    sign = "-" if x < 0 else ""
    return f"{sign}{digits[0]}.{digits[1:] or '0'}E{exponent + len(digits) - 1}"


def format_request_number(x: float) -> str:
    """Format a request argument: shortest round-trip decimal text, ``.`` as separator.

    Raises
    ------
    KstProtocolError
        For NaN and infinities: the real server would pass them to Sunrise or
        move at full step toward a limit (docs/kst-protocol.md, "Bad input on the
        real server"), so they never leave
        the client.
    """
    if not math.isfinite(x):
        raise KstProtocolError(f"refusing to send a non-finite number: {x!r}")
    text = repr(float(x))
    return "0.0" if text == "-0.0" else text


# --- requests ------------------------------------------------------------------


def build(wire: str, values: Iterable[float] = ()) -> bytes:
    """Build one request line.

    Parameters
    ----------
    wire : str
        A wire name from :data:`COMMANDS`.
    values : iterable of float
        The arguments, in the units of the command; each is written followed by
        ``_`` (the trailing ``_`` the clients always send).

    Returns
    -------
    bytes
        The ASCII line including its LF.

    Raises
    ------
    KeyError
        For an unknown command.
    KstProtocolError
        For a wrong argument count or a non-finite value.
    """
    cmd = BY_WIRE[wire]
    args = [float(v) + 0.0 for v in values]  # + 0.0 turns -0.0 into 0.0
    if cmd.n_args is None:
        if len(args) % 3 or len(args) > 21:
            raise KstProtocolError(f"{wire} takes up to 7 (joint, min, max) triples")
    elif len(args) != cmd.n_args:
        raise KstProtocolError(f"{wire} takes {cmd.n_args} numbers, got {len(args)}")
    if not all(map(math.isfinite, args)):
        for v in args:
            format_request_number(v)
    # The servo hot path: %r is format_request_number() for finite values other than -0.0.
    body = "%r_" * len(args) % tuple(args)
    return f"{wire}{body}\n".encode("ascii")


PRECISE_HAND_GUIDING_VARIANTS = (1, 2)
"""``preciseHandGuiding1`` is for the iiwa 7 R800, ``preciseHandGuiding2`` for the 14 R820."""


def build_precise_hand_guiding(
    variant: int, tool_weight: float, tool_com: Sequence[float]
) -> bytes:
    """Build ``preciseHandGuiding<variant>_<-weight>_<x>_<y>_<z>_`` as the MATLAB client does.

    Parameters
    ----------
    variant : int
        1 (iiwa 7 R800) or 2 (iiwa 14 R820).
    tool_weight : float, N
        Weight of the tool on the flange; sent negated (a force along base -z).
    tool_com : sequence of 3 float, m
        Tool centre of mass in the flange frame.

    Raises
    ------
    KstProtocolError
        For an unknown variant, a wrong COM length or a non-finite value.
    """
    if variant not in PRECISE_HAND_GUIDING_VARIANTS:
        raise KstProtocolError(f"precise hand guiding variant must be 1 or 2, got {variant}")
    com = [float(v) for v in tool_com]
    if len(com) != 3:
        raise KstProtocolError(f"tool COM takes 3 numbers, got {len(com)}")
    body = "".join(f"{format_request_number(v)}_" for v in (-float(tool_weight), *com))
    return f"preciseHandGuiding{variant}_{body}\n".encode("ascii")


@dataclass(frozen=True)
class Request:
    """A request line as the server understands it.

    Attributes
    ----------
    command : Command
        The table entry the line selects.
    values : tuple of float
        The numbers after the name, split on runs of ``_`` as Java's
        ``StringTokenizer`` does. May be fewer or more than ``command.n_args``;
        the server decides what to do with a wrong count.
    """

    command: Command
    values: tuple[float, ...]


def parse_request(line: str) -> Request | None:
    """Parse a request line; ``None`` for blank and unknown lines.

    Raises
    ------
    KstProtocolError
        If the line selects a command but carries a token that is not a number
        (the real server dies or ``nak``s on these: docs/kst-protocol.md, "Bad input on
        the real server").
    """
    cmd = dispatch(line)
    if cmd is None:
        return None
    return Request(cmd, parse_arguments(cmd, line))


def parse_arguments(cmd: Command, line: str) -> tuple[float, ...]:
    """The numbers after the name of a line that :func:`dispatch` matched to ``cmd``.

    Runs of ``_`` are merged, as Java's ``StringTokenizer`` does; a command without
    arguments ignores whatever follows its name.

    Raises
    ------
    KstProtocolError
        For a token that is not a number.
    """
    if cmd.n_args == 0:
        return ()
    rest = line[len(cmd.wire) :]
    tokens = rest.split("_")
    if tokens[-1] == "":
        del tokens[-1]
    if rest.isascii() and "" not in tokens:
        # The servo hot path, as in parse_values: on ASCII text without "_", a float() result
        # that is finite is the value Double.parseDouble gives, and everything else (NaN,
        # Infinity, suffixes, errors, overflow) takes the strict path below.
        try:
            values = tuple(map(float, tokens))
        except ValueError:
            pass
        else:
            total = sum(values)
            if total - total == 0.0:  # NaN for a non-finite value (or an overflowing sum)
                return values
    return tuple(parse_number(t) for t in rest.split("_") if t != "")


# --- replies -------------------------------------------------------------------

DONE = "done"
NAK = "nak"
INTERRUPTED = "interrupted"


def format_values(values: Sequence[float]) -> bytes:
    """Format a numeric reply line: each value as Java prints it, followed by ``_``, then LF."""
    numbers = tuple(map(float, values))
    if numbers:
        sizes = tuple(map(abs, numbers))
        total = sum(numbers)
        if total - total == 0.0 and min(sizes) >= 1e-3 and max(sizes) < 1e7:
            # The servo hot path: every value finite and where format_number is repr().
            return ("%r_" * len(numbers) % numbers + "\n").encode("ascii")
    return ("".join(f"{format_number(v)}_" for v in numbers) + "\n").encode("ascii")


def format_word(word: str) -> bytes:
    """Format a one-word reply (``done``, ``nak``, ``interrupted``)."""
    return f"{word}\n".encode("ascii")


PIN_REPLY = b"1\n\n"
"""The ``getPin…`` reply of the LTS server, with its double LF."""


def parse_values(line: str, count: int) -> tuple[float, ...]:
    """Parse a numeric reply line of exactly ``count`` numbers.

    The trailing ``_`` is optional; white space around tokens is ignored.

    Raises
    ------
    KstProtocolError
        If the line holds a word (``nak``, ``done``), another count, or a token
        that is not a number.
    """
    tokens = line.split("_")
    if tokens[-1] == "":
        del tokens[-1]
    if len(tokens) == count and line.isascii():
        # The servo hot path: a finite float() result is text Double.parseDouble accepts
        # (signs, digits, one point, an exponent, white space; "_" cannot occur). Anything
        # else (NaN, Infinity, type suffixes, empty tokens, errors) takes the strict path.
        try:
            values = tuple(map(float, tokens))
        except ValueError:
            pass
        else:
            if all(map(math.isfinite, values)):
                return values
    tokens = [t for t in line.strip().split("_") if t.strip() != ""]
    if len(tokens) != count:
        raise KstProtocolError(f"expected {count} numbers, got {len(tokens)}: {line[:80]!r}")
    return tuple(parse_number(t) for t in tokens)


def parse_pin(line: str) -> bool:
    """Parse a ``getPin…`` reply (``1`` or ``0``; the second LF is a blank line the framing skips).

    Raises
    ------
    KstProtocolError
        If the line is not the number 0 or 1.
    """
    value = parse_number(line)
    if value not in (0.0, 1.0):
        raise KstProtocolError(f"expected a pin state 0 or 1, got {line[:80]!r}")
    return value == 1.0


def parse_word(line: str, allowed: Sequence[str]) -> str:
    """Parse a one-word reply and check it is one of ``allowed``.

    Returns the word; the caller turns ``nak`` into :class:`~kstpy.errors.KstRefusedError`.

    Raises
    ------
    KstProtocolError
        If the line is not one of the allowed words.
    """
    word = line.strip()
    if word not in allowed:
        raise KstProtocolError(f"expected one of {', '.join(allowed)}, got {line[:80]!r}")
    return word


# --- framing -------------------------------------------------------------------


class LineTooLongError(KstProtocolError):
    """A line exceeded :data:`MAX_LINE_BYTES`."""


class LineSplitter:
    """Split a byte stream into lines: LF, CRLF or lone CR; blank lines skipped.

    Parameters
    ----------
    max_line : int
        Longest line kept, in bytes, without its terminator.
    discard_long : bool
        ``False`` (the client): an over-long line raises :class:`LineTooLongError`.
        ``True`` (the server): an over-long line is dropped as its bytes arrive,
        never buffered whole, and reported once by :meth:`feed`'s caller through
        :attr:`dropped`.
    """

    def __init__(self, max_line: int = MAX_LINE_BYTES, *, discard_long: bool = False) -> None:
        self._max = max_line
        self._discard_long = discard_long
        self._buffer = bytearray()
        self._skipping = False
        self.dropped = 0
        """Count of over-long lines dropped so far (``discard_long=True`` only)."""
        self.partial = False
        """Whether the bytes fed so far end inside a line (kept, or being dropped)."""

    def feed(self, data: bytes) -> list[bytes]:
        """Add received bytes; return the complete, non-blank lines they finish."""
        if (
            not self._buffer
            and not self._skipping
            and 1 < len(data) <= self._max + 1
            and data.find(b"\n") == len(data) - 1
            and b"\r" not in data
        ):
            return [data[:-1]]  # one whole LF line: the common case of a reply
        lines: list[bytes] = []
        start = 0
        n = len(data)
        while start < n:
            end = _find_terminator(data, start)
            if end < 0:
                self._append(data[start:])
                break
            self._append(data[start:end])
            if self._skipping:
                self._skipping = False
            elif self._buffer:
                lines.append(bytes(self._buffer))
            self._buffer.clear()
            start = end + 1
        self.partial = bool(self._buffer) or self._skipping
        return lines

    def _append(self, chunk: bytes) -> None:
        if self._skipping or not chunk:
            return
        if len(self._buffer) + len(chunk) > self._max:
            self._buffer.clear()
            if not self._discard_long:
                raise LineTooLongError(f"line longer than {self._max} bytes")
            self._skipping = True
            self.dropped += 1
            return
        self._buffer += chunk


def _find_terminator(data: bytes, start: int) -> int:
    lf = data.find(b"\n", start)
    cr = data.find(b"\r", start)
    if lf < 0:
        return cr
    if cr < 0:
        return lf
    return min(lf, cr)


def decode_line(raw: bytes) -> str:
    """Decode a line as ASCII.

    Raises
    ------
    KstProtocolError
        For bytes outside ASCII (the protocol never uses them).
    """
    try:
        return raw.decode("ascii")
    except UnicodeDecodeError as exc:
        raise KstProtocolError(f"non-ASCII bytes in line: {raw[:40]!r}") from exc
