"""The serial link to the emulated chip (the frames of ``c/fw_link.h``).

Cortex-M3: QEMU's ``lm3s6965evb`` with UART0 on a Unix socket this process listens on.
With ``count_instructions`` QEMU runs one instruction per translation block and logs
every executed block into a FIFO; a thread counts the lines between the addresses of
``fw_mark_begin`` and ``fw_mark_end``, which is the number of executed instructions of
each marked section (exact; QEMU does not model cycles).

ATmega328P: the ``simavr_link`` host program runs the image in simavr and joins USART0
to its stdin/stdout; the firmware's Timer1 counts the CPU cycles of each marked section.
"""

from __future__ import annotations

import os
import re
import socket
import struct
import subprocess
import tempfile
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import TypeVar

from mwip.codegen._common import TRACKING_KINDS
from mwip.control.base import CompiledController
from mwip.errors import EmulationError
from mwip.firmware._build import Firmware
from mwip.sim.loop import simulate
from mwip.sim.result import SimulationResult
from mwip.sim.scenario import Scenario

__all__ = ["Link", "closed_loop"]

_TIMEOUT_S = 60.0  # per reply: generous for the instruction-tracing mode


class Link:
    """A running emulated chip with the PIL firmware, driven frame by frame.

    Use as a context manager; :meth:`close` ends the emulator.

    Parameters
    ----------
    firmware : Firmware
    count_instructions : bool
        Cortex-M3 only: count the executed instructions of every step (about 30 times
        slower; the counts are available after :meth:`close` in :attr:`instruction_counts`).
    """

    def __init__(self, firmware: Firmware, *, count_instructions: bool = False):
        self.firmware = firmware
        self._real = "d" if firmware.real_size == 8 else "f"
        self._tmp = tempfile.TemporaryDirectory(prefix="mwip-pil-")
        self._proc: subprocess.Popen | None = None
        self._sock: socket.socket | None = None
        self._reader: threading.Thread | None = None
        self._counts: list[int] = []
        self._marked: list[str] = []  # "S" or "L" per marked section sent, in order
        self.count_instructions = count_instructions and firmware.target.name == "cortex-m3"
        self._stderr = Path(self._tmp.name) / "stderr.txt"
        self._acks = 0  # 'a' replies not yet read (applied() does not wait for its reply)
        # The byte stream to the chip: the simavr program's pipes or QEMU's UART socket.
        self._write: Callable[[bytes], object]
        self._read: Callable[[int], bytes]
        try:
            self._start()
            self._hello()
        except BaseException:
            self.close()
            raise

    # --- set-up ----------------------------------------------------------------
    def _start(self) -> None:
        err = self._stderr.open("wb")
        if self.firmware.target.name == "atmega328p":
            self._proc = subprocess.Popen(
                [str(self.firmware.link_program), str(self.firmware.elf), "16000000"],
                stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=err, bufsize=0,
            )  # fmt: skip
            stdin, stdout = self._proc.stdin, self._proc.stdout
            if stdin is None or stdout is None:  # never: both are pipes
                raise EmulationError("the simavr link program has no stdin/stdout pipe")
            self._write = stdin.write
            self._read = stdout.read
            return
        path = os.path.join(self._tmp.name, "uart0")
        server = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        server.bind(path)
        server.listen(1)
        server.settimeout(_TIMEOUT_S)
        cmd = ["qemu-system-arm", "-M", "lm3s6965evb", "-display", "none", "-monitor", "none",
               "-nodefaults", "-net", "none", "-chardev", f"socket,id=uart0,path={path}",
               "-serial", "chardev:uart0", "-semihosting-config", "enable=on,target=native",
               "-kernel", str(self.firmware.elf)]  # fmt: skip
        if self.count_instructions:
            fifo = os.path.join(self._tmp.name, "trace")
            os.mkfifo(fifo)
            cmd += ["-singlestep", "-d", "exec,nochain", "-D", fifo]
            self._reader = threading.Thread(target=self._count_trace, args=(fifo,), daemon=True)
            self._reader.start()
        self._proc = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=err, stderr=err)
        try:
            self._sock, _ = server.accept()
        except TimeoutError:
            raise EmulationError(f"QEMU did not connect its UART: {self._stderr_text()}") from None
        finally:
            server.close()
        self._sock.settimeout(_TIMEOUT_S)
        self._write = self._sock.sendall
        self._read = self._sock.recv

    def _count_trace(self, fifo: str) -> None:
        """Count the logged instructions of each marked section (runs in a thread)."""
        begin, end = self.firmware.markers
        marker = re.compile(rb"\[[0-9a-f]{8}/(%08x|%08x)/" % (begin, end))
        begin_hex = b"%08x" % begin
        line = 0
        start = None
        tail = b""
        with open(fifo, "rb", buffering=0) as fh:
            while chunk := fh.read(1 << 20):
                buf = tail + chunk
                cut = buf.rfind(b"\n") + 1
                buf, tail = buf[:cut], buf[cut:]
                pos = 0
                for m in marker.finditer(buf):
                    line += buf.count(b"\n", pos, m.start())
                    pos = m.start()
                    if m.group(1) == begin_hex:
                        start = line
                    elif start is not None:
                        self._counts.append(line - start)
                        start = None
                line += buf.count(b"\n", pos)

    def _hello(self) -> None:
        size, kind, ndo, code = struct.unpack("<4B", self._exchange(b"H", b"h", 4))
        fw = self.firmware
        if size != fw.real_size or code != fw.target.code:
            raise EmulationError(
                f"the firmware answered with a {size}-byte real for target {code}; "
                f"expected {fw.real_size} bytes for {fw.target.name} (rebuild it)"
            )
        self.kind, self.uses_ndo = kind, bool(ndo)

    # --- frames ----------------------------------------------------------------
    def _recv(self, n: int) -> bytes:
        data = b""
        while len(data) < n:
            try:
                chunk = self._read(n - len(data))
            except TimeoutError:
                chunk = b""
            if not chunk:
                raise EmulationError(
                    f"the emulated {self.firmware.target.name} stopped answering "
                    f"({self._stderr_text() or 'no message'})"
                )
            data += chunk
        return data

    def _exchange(self, frame: bytes, tag: bytes, n: int) -> bytes:
        self._write(frame)
        reply = self._recv(self._acks + 1 + n)
        if reply[: self._acks] != b"a" * self._acks:
            raise EmulationError(f"the firmware answered {reply[:1]!r} to b'A' (expected b'a')")
        reply = reply[self._acks :]
        self._acks = 0
        if reply[:1] != tag:
            raise EmulationError(
                f"the firmware answered {reply[:1]!r} to {frame[:1]!r} (expected {tag!r})"
            )
        return reply[1:]

    def reset(self, y) -> None:
        """``mwip_ctrl_reset`` with measurement ``y`` (5 values)."""
        self._exchange(b"R" + struct.pack("<5" + self._real, *y), b"r", 0)

    @property
    def takes_command(self) -> bool:
        """Whether the firmware's controller tracks a command (its 'S' frame carries it)."""
        return self.kind in TRACKING_KINDS

    def step(self, y, command=None) -> tuple[tuple[float, float], int]:
        """``mwip_ctrl_step``: ((u_r, u_l) in N m, the chip's counter of the step).

        ``command`` = (v_d (m/s), omega_d (rad/s)) goes with y to a controller that tracks
        one (:attr:`takes_command`; default zeros: hold); the others take none.
        """
        self._marked.append("S")
        n = 2 * self.firmware.real_size + 4
        values = list(y)
        if self.takes_command:
            values += [0.0, 0.0] if command is None else list(command)
        elif command is not None:
            raise EmulationError(
                f"the firmware's controller (kind {self.kind}) takes no command; got {command!r}"
            )
        frame = b"S" + struct.pack(f"<{len(values)}" + self._real, *values)
        data = self._exchange(frame, b"u", n)
        ur, ul, counter = struct.unpack("<2" + self._real + "I", data)
        return (ur, ul), counter

    def applied(self, torque) -> None:
        """``mwip_ctrl_applied`` with the torque actually applied (N m).

        Sent without waiting: its acknowledgement is read with the next reply, so a
        period costs one round trip.
        """
        self._write(b"A" + struct.pack("<2" + self._real, *torque))
        self._acks += 1

    def io_reset(self, counts) -> None:
        """Call ``mwip_io_reset`` with the encoder counts one period before the first sample.

        The next :meth:`io_step` also resets the controller.
        """
        self._exchange(b"I" + struct.pack("<2i", *(int(c) for c in counts)), b"i", 0)

    def io_step(self, raw, command=None) -> tuple[tuple, tuple, tuple, tuple[int, int, int]]:
        """Run one sample of the firmware with the io block.

        Raw readings (gyro rad/s, accelerometer x and z m/s^2, encoder counts right and
        left) and, for a tracking controller, the command (v_d, omega_d; default zeros)
        -> (y, torque, duty, counters of the three sections: sense, controller, duty).
        """
        self._marked += ["IS", "S", "ID"]
        r = self._real
        frame = b"T" + struct.pack("<3" + r + "2i", raw[0], raw[1], raw[2], int(raw[3]),
                                   int(raw[4]))  # fmt: skip
        if self.takes_command:
            frame += struct.pack("<2" + r, *((0.0, 0.0) if command is None else command))
        data = self._exchange(frame, b"t", 9 * self.firmware.real_size + 12)
        v = struct.unpack("<9" + r + "3I", data)
        return v[0:5], v[5:7], v[7:9], v[9:12]

    def known_loop(self, n: int) -> int:
        """Run the target's calibration loop of ``n`` >= 1 passes; the chip's counter."""
        self._marked.append("L")
        return struct.unpack("<I", self._exchange(b"L" + struct.pack("<I", n), b"l", 4))[0]

    def stack(self) -> tuple[int, int]:
        """(bytes of stack never written since reset, stack size), bytes."""
        return struct.unpack("<2I", self._exchange(b"M", b"m", 8))

    # --- counts and shutdown ---------------------------------------------------------
    @property
    def instruction_counts(self) -> dict[str, list[int]]:
        """Instructions of each marked section by kind.

        "S" steps, "L" loops, "IS" and "ID" the io block's sense and duty; only complete
        after :meth:`close`.
        """
        out: dict[str, list[int]] = {"S": [], "L": [], "IS": [], "ID": []}
        for kind, count in zip(self._marked, self._counts, strict=False):
            out[kind].append(count)
        return out

    def _stderr_text(self) -> str:
        try:
            text = self._stderr.read_text(errors="replace")
        except OSError:
            return ""
        noise = ("has no peer", "Timer with period zero")
        return "; ".join(ln for ln in text.splitlines() if ln and not any(s in ln for s in noise))

    def close(self) -> None:
        """End the emulation (waits for the emulator and the trace counter)."""
        proc = self._proc
        if proc is not None and proc.poll() is None:
            try:
                self._write(b"Q")
                if proc.stdin is not None:
                    proc.stdin.close()
            except OSError:
                pass
            try:
                proc.wait(timeout=10 if not self.count_instructions else 120)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
        if self._sock is not None:
            self._sock.close()
            self._sock = None
        if proc is not None and proc.stdout is not None:
            proc.stdout.close()
        if self._reader is not None:
            self._reader.join(timeout=120)
            self._reader = None
        self._proc = None
        self._tmp.cleanup()

    def __enter__(self) -> Link:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


_PIL = TypeVar("_PIL")


def closed_loop(
    pil_class: Callable[[Link, CompiledController], _PIL],
    firmware: Firmware,
    controller: CompiledController,
    scenario: Scenario,
    count_instructions: bool,
) -> tuple[_PIL, Link, SimulationResult, int, float]:
    """``simulate`` with ``pil_class(link, controller)`` on the emulated chip.

    Returns
    -------
    tuple
        (the PIL controller, its closed link, the result, the peak stack in bytes, the
        wall time in s).
    """
    t0 = time.perf_counter()
    with Link(firmware, count_instructions=count_instructions) as link:
        pil = pil_class(link, controller)
        result = simulate(pil, scenario)
        unused, size = link.stack()
    return pil, link, result, int(size - unused), time.perf_counter() - t0
