"""Fuzzing the driver against a misbehaving server, through the fault-injecting proxy.

Hypothesis draws a session (getters, outputs, PTP motions, servo sessions with several steps),
the moment a fault starts, its direction and the fault itself: replies or requests split into
small writes, coalesced, delayed within or past the timeout, dropped, garbled (truncated,
wrong separators, binary, a word where numbers belong, duplicated, endless), the connection
cut, stalled in the middle of a line, or a slow drip of bytes. The server
(:class:`proxy.ScriptedServer`) echoes every servo target as the measured joints, so a reply
read by the wrong request is visible as a wrong value.

The properties, for every call of every session:

* it returns within its own timeout (an outer guard a second longer calls it a hang);
* it returns the right value, or raises a :class:`~kstpy.errors.KstError`; nothing else;
* after an error the connection is unusable (failed or closed, and every later call raises
  :class:`~kstpy.errors.KstStateError`), never out of step: no later call succeeds;
* under a benign fault (split, coalesced, short delay, fast drip) every call succeeds.
"""

from __future__ import annotations

import asyncio
from collections.abc import Awaitable, Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from proxy import FaultProxy, Faults, LineEdit, LineFilter, Reply, ScriptedServer, table_responder

import kstpy
from kstpy import protocol
from kstpy.errors import KstError, KstStateError
from kstpy.servo import JointServo

SHORT = 0.15
"""s, call timeout while a harmful fault is active: such calls are expected to fail."""
LONG = 3.0
"""s, call timeout while a benign fault is active: such calls must succeed."""
GUARD = 1.0
"""s beyond a call's own budget after which the test calls it a hang."""
FAST_EXAMPLES = 60
SOAK_EXAMPLES = 1500

JOINT_TARGETS = st.lists(
    st.floats(-2.0, 2.0, allow_nan=False, allow_infinity=False), min_size=7, max_size=7
).map(lambda values: np.array(values))


def echo_responder() -> Callable[[str], Reply]:
    """The command table, except that servo feedback echoes the target as measured joints."""
    table = table_responder(motion_time=0.005)

    def respond(line: str) -> Reply:
        command = protocol.dispatch(line)
        if command is not None and command.wire in ("jpJP_", "jpEEfFrelEEF_"):
            request = protocol.parse_request(line)
            assert request is not None
            return protocol.format_values(request.values[: command.reply_values])
        return table(line)

    return respond


# --- operations -----------------------------------------------------------------------------


@dataclass(frozen=True)
class Op:
    """One call of the session: ``kind`` and, for targets, the joints (7,) rad."""

    kind: str
    q: tuple[float, ...] = ()

    def budget(self, timeout: float) -> float:
        """The longest the call may take by its own timeouts, s."""
        return 4 * timeout if self.kind == "ptp" else 2 * timeout


@st.composite
def sessions(draw: st.DrawFn) -> list[Op]:
    """A few calls of the robot API; a servo session is ``servo-start``, steps, ``servo-stop``."""
    ops: list[Op] = []
    for _ in range(draw(st.integers(1, 4))):
        kind = draw(st.sampled_from(["joints", "led", "force", "ptp", "servo"]))
        if kind == "servo":
            ops.append(Op("servo-start"))
            for q in draw(st.lists(JOINT_TARGETS, min_size=1, max_size=4)):
                ops.append(Op(draw(st.sampled_from(["step", "step-force"])), tuple(q)))
            ops.append(Op("servo-stop"))
        elif kind == "ptp":
            ops.append(Op("ptp", tuple(draw(JOINT_TARGETS))))
        else:
            ops.append(Op(kind))
    return ops


class Session:
    """Runs :class:`Op` calls on one robot and checks each value."""

    def __init__(self, robot: kstpy.Robot) -> None:
        self.robot = robot
        self.servo: JointServo | None = None

    async def run(self, op: Op, timeout: float) -> None:
        robot = self.robot
        robot.timeout = robot.motion_timeout = timeout
        if op.kind == "joints":
            assert (await robot.get_joint_positions()).shape == (7,)
        elif op.kind == "force":
            assert (await robot.get_eef_force()).tolist() == [1.0, 2.0, 3.0]
        elif op.kind == "led":
            await robot.set_blue_led(True)
        elif op.kind == "ptp":
            await robot.move_ptp_joints(np.array(op.q), rel_vel=0.5)
        elif op.kind == "servo-start":
            self.servo = robot.direct_servo_joints(settle_time=0.0, timeout=timeout)
            await self.servo.start()
        elif self.servo is None:
            raise AssertionError(f"{op.kind} outside a servo session")
        elif op.kind == "step":
            assert (await self.servo.step(np.array(op.q), timeout=timeout)).tolist() == list(op.q)
        elif op.kind == "step-force":
            force = await self.servo.step_eef_force(np.array(op.q), timeout=timeout)
            assert force.tolist() == list(op.q[:3])
        else:
            await self.servo.stop(timeout=timeout)


# --- faults -----------------------------------------------------------------------------------


def from_now_on(selector: Callable[[int], bool]) -> LineFilter:
    """A line filter counting lines from the first one it sees (the fault's onset)."""
    first: list[int] = []

    def select(index: int, _line: bytes) -> bool:
        if not first:
            first.append(index)
        return selector(index - first[0])

    return select


def garble(kind: str, which: int) -> LineEdit:
    """Damage line ``which`` (counted from the onset) in a way no client can read as valid."""
    chosen = from_now_on(lambda i: i == which)
    edits: dict[str, Callable[[bytes], bytes]] = {
        "truncate": lambda line: line[: max(1, len(line) // 2)] + b"x\n",
        "comma": lambda line: line.replace(b".", b",") + b"" if b"." in line else b"0,5_\n",
        "binary": lambda line: b"\xff\xfe" + line,
        "word": lambda line: b"done\n" if line.rstrip().endswith(b"_") else b"7.5_\n",
        "duplicate": lambda line: line + line,
        "endless": lambda _line: b"9" * 10_000,
        "cr": lambda line: line[: len(line) // 2] + b"\r" + line[len(line) // 2 :],
    }
    edit = edits[kind]
    return lambda index, line: edit(line) if chosen(index, line) else line


@dataclass(frozen=True)
class FaultPlan:
    """When a fault starts (before op ``onset``), where it acts and whether calls must survive."""

    onset: int
    to_client: Faults
    to_server: Faults
    benign: bool
    label: str


_GARBLES = ["truncate", "comma", "binary", "word", "duplicate", "endless", "cr"]
_KINDS: dict[str, tuple[bool, st.SearchStrategy[Faults]]] = {
    "split": (True, st.builds(lambda n: Faults(split=n, split_gap=0.0005), st.integers(1, 9))),
    "coalesce": (
        True,
        st.builds(lambda n: Faults(coalesce=n, coalesce_window=0.02), st.integers(2, 3)),
    ),
    "short-delay": (True, st.builds(lambda d: Faults(delay=d), st.floats(0.0, 0.02))),
    "fast-drip": (True, st.builds(lambda d: Faults(drip=d), st.floats(0.0001, 0.0005))),
    "late": (False, st.builds(lambda d: Faults(delay=d), st.floats(2 * SHORT, 3 * SHORT))),
    "drop": (
        False,
        st.builds(lambda n: Faults(drop=from_now_on(lambda i: i == n)), st.integers(0, 3)),
    ),
    "garble": (
        False,
        st.builds(
            lambda kind, n: Faults(garble=garble(kind, n)),
            st.sampled_from(_GARBLES),
            st.integers(0, 3),
        ),
    ),
    "cut": (False, st.builds(lambda n: Faults(cut_after=n), st.integers(0, 3))),
    "stall": (
        False,
        st.builds(lambda n: Faults(stall=from_now_on(lambda i: i == n)), st.integers(0, 3)),
    ),
    "slow-drip": (False, st.builds(lambda d: Faults(drip=d), st.floats(0.01, 0.03))),
}
"""Each fault kind: whether calls must survive it, and its parameters."""


@st.composite
def fault_plans(draw: st.DrawFn, length: int) -> FaultPlan:
    onset = draw(st.integers(0, length - 1))
    kind = draw(st.sampled_from(sorted(_KINDS)))
    benign, parameters = _KINDS[kind]
    faults = draw(parameters)
    if draw(st.sampled_from(["to-client", "to-server"])) == "to-client":
        return FaultPlan(onset, faults, Faults(), benign, f"{kind} to-client")
    return FaultPlan(onset, Faults(), faults, benign, f"{kind} to-server")


@st.composite
def cases(draw: st.DrawFn) -> tuple[list[Op], FaultPlan]:
    ops = draw(sessions())
    return ops, draw(fault_plans(len(ops)))


# --- the property --------------------------------------------------------------------------------


async def guarded(call: Awaitable[Any], budget: float) -> Any:
    """Await ``call``; a builtin TimeoutError (not a KstError) means it hung past its budget."""
    return await asyncio.wait_for(call, budget + GUARD)


async def error_of(call: Awaitable[None], budget: float) -> KstError | None:
    """The typed error ``call`` ends in, or None if it succeeds; any other exception escapes."""
    try:
        await guarded(call, budget)
    except KstError as error:
        return error
    return None


async def check_session(ops: list[Op], plan: FaultPlan, outcomes: dict[str, int]) -> None:
    async with (
        ScriptedServer(echo_responder()) as server,
        FaultProxy(server.port) as proxy,
    ):
        robot = await kstpy.connect("127.0.0.1", proxy.port, timeout=LONG, settle_time=0.0)
        session = Session(robot)
        failure: KstError | None = None
        timeout = LONG
        try:
            for index, op in enumerate(ops):
                if index == plan.onset:
                    proxy.to_client, proxy.to_server = plan.to_client, plan.to_server
                    timeout = LONG if plan.benign else SHORT
                error = await error_of(session.run(op, timeout), op.budget(timeout))
                if error is None:
                    assert failure is None, f"{op.kind} succeeded after {failure!r}"
                    continue
                assert not plan.benign or index < plan.onset, f"{plan.label}: {error!r}"
                assert not robot.connection.is_open, f"{error!r} left the connection open"
                if failure is not None:
                    assert isinstance(error, KstStateError), repr(error)
                failure = failure or error
            outcome = "survived" if failure is None else type(failure).__name__
            key = f"{plan.label}: {outcome}"
            outcomes[key] = outcomes.get(key, 0) + 1
            if failure is None and not robot.connection.is_open:
                with pytest.raises(KstStateError):
                    await guarded(robot.get_joint_positions(), SHORT)
        finally:
            robot.abort()


@pytest.mark.parametrize(
    "examples", [FAST_EXAMPLES, pytest.param(SOAK_EXAMPLES, marks=pytest.mark.slow)]
)
def test_every_call_under_any_fault_ends_right_or_typed_and_never_out_of_step(
    examples: int,
) -> None:
    outcomes: dict[str, int] = {}

    @settings(
        max_examples=examples,
        derandomize=True,
        database=None,
        deadline=None,
        suppress_health_check=[HealthCheck.too_slow],
    )
    @given(cases())
    def check(case: tuple[list[Op], FaultPlan]) -> None:
        asyncio.run(check_session(*case, outcomes))

    check()
    print(f"driver fuzz, {sum(outcomes.values())} sessions:")
    for key, count in sorted(outcomes.items()):
        print(f"  {key}: {count}")
    assert any(key.endswith("survived") for key in outcomes)
    assert any(not key.endswith("survived") for key in outcomes)
