"""Soak the simulator with hostile clients over a real socket; print counts and outcomes.

Starts ``kst-fake-robot`` (``python -m fake_robot --clock lockstep --arm kinematic``) as a
subprocess and runs many hostile sessions against it, one client after the other. Each session
drives the server into a random state (idle, a PTP motion, joint, Cartesian or velocity servo,
impedance), sends a random hostile stream (random binary, every command with hostile
arguments: NaN, infinities, 1e400, comma decimals, wrong counts, limit-adjacent values; 100 kB
lines; sometimes an unterminated multi-MB line), then ``getPin3``, and checks:

* the server answers in order: exactly the pin replies the stream earned arrive, then the probe's;
  a stream with an ``end`` line closes the session;
* every reply line is a well-formed KST reply;
* the arm is inside its joint range (``getJointsPositions`` from the next session);
* every ``--check-every`` sessions a clean kstpy client is served correctly (posture read, PTP
  home, three servo steps);
* the resident memory of the server process stays bounded (sampled after every session).

Run: ``.venv/bin/python bench/soak_server.py [--sessions 2000] [--seed 1] [--check-every 50]``.
Exit status 0 when every check held, 1 otherwise.
"""

from __future__ import annotations

import argparse
import asyncio
import random
import re
import subprocess
import sys
import time
from collections import Counter
from pathlib import Path

import numpy as np

import kstpy
from kstpy import protocol
from kstpy.models import load_model

HOST = "127.0.0.1"
MODEL = load_model()
HOME = np.array(MODEL.homes["rehab"])
REPLY = re.compile(rb"done|nak|interrupted|1|((-?(NaN|Infinity|[0-9]+\.[0-9]+(E-?[0-9]+)?))_)+")
STATES = ("idle", "motion", "servo-joint", "servo-cartesian", "servo-velocity", "impedance")
START = {
    "servo-joint": b"startDirectServoJoints\n",
    "servo-cartesian": b"stDcEEf_\n",
    "servo-velocity": b"stVelDcJoint_\n",
    "impedance": b"startSmartImpedneceJoints_1.0_0_0_50_1000_100_5_\n",
}
TOKENS = [
    "NaN", "-NaN", "Infinity", "-Infinity", "1e308", "-1e308", "1e400", "4.9E-324", "1,5", "",
    " ", "abc", "0x1p3", "9" * 300, "-0.0", "1d", ".", "-", "e5", "\x00", "\xff",
]  # fmt: skip
WIRES = [c.wire for c in protocol.COMMANDS if c.wire != "end"]


def hostile_line(rng: random.Random) -> bytes:
    edges = np.concatenate([MODEL.position_min, MODEL.position_max, MODEL.velocity_max])
    pool = TOKENS + [repr(float(x)) for x in np.nextafter(edges, 10 * edges)]
    count = rng.choice([0, 1, 3, 6, 7, 8, 21, 22, 100])
    tokens = [
        rng.choice(pool) if rng.random() < 0.6 else repr(rng.uniform(-3.5, 3.5))
        for _ in range(count)
    ]
    return (rng.choice(WIRES) + "".join(t + "_" for t in tokens)).encode("latin-1")


def hostile_stream(rng: random.Random) -> bytes:
    pieces = []
    for _ in range(rng.randint(1, 40)):
        kind = rng.random()
        if kind < 0.15:
            pieces.append(rng.randbytes(rng.randint(1, 2000)))
        elif kind < 0.2:
            pieces.append(b"jpJP_" + b"1" * 100_000)
        else:
            pieces.append(hostile_line(rng))
    if rng.random() < 0.02:
        pieces.insert(rng.randrange(len(pieces) + 1), b"end" + rng.randbytes(3).hex().encode())
    stream = b"\n".join(pieces)
    if rng.random() < 0.05:
        stream += b"\n" + b"7" * rng.randint(1_000_000, 5_000_000)
    return stream


def earned(data: bytes) -> tuple[int, bool]:
    """Pin replies the stream's lines earn before any ``end``, and whether one ends it."""
    pins = 0
    for raw in protocol.LineSplitter(discard_long=True).feed(data):
        command = protocol.dispatch(raw.decode("latin-1"))
        if command is None:
            continue
        if command.wire == "end":
            return pins, True
        pins += command.reply is protocol.ReplyKind.PIN
    return pins, False


def resident_kib(pid: int) -> int:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1])
    return 0


async def enter(reader: asyncio.StreamReader, writer: asyncio.StreamWriter, state: str) -> None:
    if state == "motion":
        target = HOME.copy()
        target[0] = 1.0
        writer.write(b"jRelVel_0.05_\njp_" + "".join(f"{v!r}_" for v in target.tolist()).encode())
        writer.write(b"\ndoPTPinJS\n")
        replies = 3
    elif state in START:
        writer.write(START[state])
        replies = 1
    else:
        return
    for _ in range(replies):
        line = await asyncio.wait_for(reader.readline(), 10.0)
        if line != b"done\n":
            raise AssertionError(f"could not enter {state}: {line!r}")


async def session(port: int, rng: random.Random, counts: Counter[str]) -> None:
    reader, writer = await asyncio.open_connection(HOST, port, limit=2**24)
    ends = False
    try:
        writer.write(b"getJointsPositions\n")
        q = np.array(protocol.parse_values((await reader.readline()).decode().strip(), 7))
        if not np.all((q >= MODEL.position_min) & (q <= MODEL.position_max)):
            counts["FAIL arm out of range"] += 1
        state = rng.choice(STATES)
        counts[f"state {state}"] += 1
        await enter(reader, writer, state)
        stream = hostile_stream(rng)
        pins, ends = earned(stream + b"\n")  # the probe's LF ends the last line
        counts["lines sent"] += stream.count(b"\n") + 1
        counts["bytes sent"] += len(stream)
        writer.write(stream + b"\ngetPin3\n")
        await writer.drain()
        if ends:
            await asyncio.wait_for(reader.read(), 10.0)  # everything up to the server's close
            counts["sessions ended by an end line"] += 1
            return
        seen = 0
        while seen < pins + 1:
            line = await asyncio.wait_for(reader.readline(), 10.0)
            if not line:
                counts["FAIL connection closed"] += 1
                return
            body = line.rstrip(b"\n")
            seen += body == b"1"
            counts["replies checked"] += 1
            if body and not REPLY.fullmatch(body):
                counts["FAIL malformed reply"] += 1
    except ConnectionError:
        # After an end line the server closes with our bytes unread: a reset, as expected.
        counts["sessions ended by an end line" if ends else "FAIL connection reset"] += 1
    except TimeoutError:
        counts["FAIL no answer within 10 s"] += 1
    finally:
        writer.transport.abort()


async def clean_client(port: int) -> bool:
    async with await kstpy.connect(HOST, port, timeout=10.0, settle_time=0.0) as robot:
        q = await robot.get_joint_positions()
        if not np.all((q >= MODEL.position_min) & (q <= MODEL.position_max)):
            return False
        await robot.move_ptp_joints(HOME, rel_vel=1.0)
        async with robot.direct_servo_joints() as servo:
            for _ in range(3):
                if not np.allclose(await servo.step(HOME), HOME, atol=1e-6):
                    return False
    return True


async def soak(port: int, pid: int, sessions: int, seed: int, check_every: int) -> Counter[str]:
    rng = random.Random(seed)
    counts: Counter[str] = Counter()
    counts["rss start KiB"] = resident_kib(pid)
    for n in range(1, sessions + 1):
        await session(port, rng, counts)
        counts["sessions"] += 1
        counts["rss max KiB"] = max(counts["rss max KiB"], resident_kib(pid))
        if n % check_every == 0:
            ok = await clean_client(port)
            counts["clean clients served" if ok else "FAIL clean client"] += 1
    counts["rss end KiB"] = resident_kib(pid)
    return counts


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sessions", type=int, default=2000)
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--check-every", type=int, default=50)
    args = parser.parse_args()
    command = [sys.executable, "-m", "fake_robot", "--port", "0", "--clock", "lockstep"]
    process = subprocess.Popen(
        [*command, "--arm", "kinematic"],
        stdout=subprocess.PIPE,
        stderr=subprocess.DEVNULL,
        text=True,
    )
    try:
        assert process.stdout is not None
        port = int(process.stdout.readline().strip().rsplit(":", 1)[1])
        started = time.monotonic()
        counts = asyncio.run(soak(port, process.pid, args.sessions, args.seed, args.check_every))
        elapsed = time.monotonic() - started
    finally:
        process.terminate()
        try:
            process.wait(10)
        except subprocess.TimeoutExpired:
            process.kill()
    alive = "yes" if process.returncode == 0 else f"exit status {process.returncode}"
    print(f"soak_server: {args.sessions} hostile sessions, seed {args.seed}, {elapsed:.0f} s")
    for key, value in sorted(counts.items()):
        print(f"  {key:40s} {value}")
    print(f"  {'clean SIGTERM exit':40s} {alive}")
    failures = sum(v for k, v in counts.items() if k.startswith("FAIL"))
    growth = counts["rss max KiB"] - counts["rss start KiB"]
    print(f"  {'rss growth KiB':40s} {growth}")
    print(f"result: {'OK' if failures == 0 and growth < 32 * 1024 else 'FAILED'}")
    return 0 if failures == 0 and growth < 32 * 1024 else 1


if __name__ == "__main__":
    raise SystemExit(main())
