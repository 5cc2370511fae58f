"""The OET function generator on PyVISA: SCPI dialects kept as data.

    field = VisaFieldGenerator.open("TCPIP0::192.0.2.5::INSTR", "keysight-33500",
                                    max_amplitude_vpp=30.0)

Every command is followed by the instrument's error queue (an error becomes a
:class:`DeviceError` naming the command and the instrument's words), every setting is
read back, and every call has a short timeout (a silent instrument is a
:class:`DeviceTimeout`). Numbers are written as ``1.000000E+05``. Read and write
terminations are both set: PyVISA's default write termination ``\\r\\n`` makes some
instruments (and pyvisa-sim) ignore a command without a word.
"""

from __future__ import annotations

import contextlib
import re
import threading
import warnings
from dataclasses import dataclass
from typing import Any

from hardware.interfaces import DeviceError, DeviceTimeout, FieldGenerator

_LOCK_WAIT_S = 0.2  # emergency_off goes ahead without the lock after this long


@dataclass(frozen=True)
class Dialect:
    """One instrument family's SCPI. Templates take ``{ch}``, ``{frequency}``, ``{amplitude}``
    and ``{state}``; a pattern's first group is the value read back."""

    name: str
    makers: tuple[str, ...]  # what the maker field of *IDN? may say
    models: tuple[str, ...]  # model prefixes of the family
    setup: tuple[str, ...]  # once at open: waveform, units, load
    output: str
    output_states: tuple[str, str]  # (off, on) as written
    output_query: str
    output_pattern: str
    frequency: str
    frequency_query: str
    frequency_pattern: str
    amplitude: str
    amplitude_query: str
    amplitude_pattern: str
    error_query: str = "SYST:ERR?"


_NUMBER = r"([-+]?\d+(?:\.\d*)?(?:[Ee][-+]?\d+)?)"

DIALECTS: dict[str, Dialect] = {
    # Keysight (formerly Agilent) 33500B and 33600A Trueform generators
    "keysight-33500": Dialect(
        name="keysight-33500", makers=("Keysight", "Agilent"), models=("335", "336"),
        setup=("SOUR{ch}:FUNC SIN", "SOUR{ch}:VOLT:UNIT VPP", "OUTP{ch}:LOAD {load}"),
        output="OUTP{ch} {state}", output_states=("0", "1"),
        output_query="OUTP{ch}?", output_pattern=r"^\s*\+?([01])\s*$",
        frequency="SOUR{ch}:FREQ {frequency}", frequency_query="SOUR{ch}:FREQ?",
        frequency_pattern=rf"^\s*{_NUMBER}\s*$",
        amplitude="SOUR{ch}:VOLT {amplitude}", amplitude_query="SOUR{ch}:VOLT?",
        amplitude_pattern=rf"^\s*{_NUMBER}\s*$"),
    # Siglent SDG (1000X, 2000X, 6000X): the basic wave is set whole, and read back whole
    "siglent-sdg": Dialect(
        name="siglent-sdg", makers=("Siglent",), models=("SDG",),
        setup=(),
        output="C{ch}:OUTP {state}", output_states=("OFF", "ON"),
        output_query="C{ch}:OUTP?", output_pattern=r"OUTP\s+(ON|OFF)\b",
        frequency="C{ch}:BSWV WVTP,SINE,FRQ,{frequency},AMP,{amplitude}",
        frequency_query="C{ch}:BSWV?", frequency_pattern=rf"FRQ,{_NUMBER}",
        amplitude="C{ch}:BSWV WVTP,SINE,FRQ,{frequency},AMP,{amplitude}",
        amplitude_query="C{ch}:BSWV?", amplitude_pattern=rf"AMP,{_NUMBER}"),
}


def scpi_number(value: float) -> str:
    """``1.000000E+05``: the form every SCPI parser takes."""
    return f"{value:.6E}"


class VisaFieldGenerator(FieldGenerator):
    """A SCPI function generator on one VISA resource (one channel drives the electrodes)."""

    def __init__(self, resource: Any, dialect: Dialect, channel: int, max_amplitude_vpp: float,
                 frequency_hz: float, amplitude_vpp: float, load: str = "INF") -> None:
        self._resource = resource
        self._dialect = dialect
        self._channel = channel
        self.max_amplitude_vpp = max_amplitude_vpp
        self._frequency_hz = frequency_hz
        self._amplitude_vpp = amplitude_vpp
        self._load = load
        self._lock = threading.Lock()
        self.identity = ""

    @classmethod
    def open(cls, resource_name: str, dialect: str, *, channel: int = 1, library: str = "",
             timeout_ms: int = 500, max_amplitude_vpp: float, frequency_hz: float,
             amplitude_vpp: float, load: str = "INF") -> VisaFieldGenerator:
        """Open, confirm the instrument by ``*IDN?``, clear its errors, switch the output off
        and set it up; raises DeviceError or DeviceTimeout (one line)."""
        import pyvisa

        try:
            manager = pyvisa.ResourceManager(library)
        except (OSError, ValueError, pyvisa.errors.Error) as exc:
            raise DeviceError(f"field generator: no VISA library {library or '(system)'}: {exc}") from None
        try:
            resource = manager.open_resource(resource_name, read_termination="\n",
                                             write_termination="\n", timeout=timeout_ms)
        except pyvisa.errors.VisaIOError as exc:
            raise DeviceError(f"field generator: cannot open {resource_name}: {exc.description}") from None
        field = cls(resource, DIALECTS[dialect], channel, max_amplitude_vpp, frequency_hz,
                    amplitude_vpp, load)
        try:
            field._start(resource_name)
        except BaseException:
            field.close()
            raise
        return field

    def _start(self, resource_name: str) -> None:
        d = self._dialect
        self.identity = self._query("*IDN?").strip()
        fields = [part.strip() for part in self.identity.split(",")]
        maker, model = (fields + ["", ""])[:2]
        if not (any(m.lower() in maker.lower() for m in d.makers)
                and any(model.upper().startswith(p.upper()) for p in d.models)):
            raise DeviceError(f"field generator: {resource_name} is {self.identity!r}, not a "
                              f"{d.name} instrument")
        self._write("*CLS", check=False)  # errors left by whoever used it before
        self.set_output(False)
        for command in d.setup:
            self._write(command.format(ch=self._channel, load=self._load))
        self.set_amplitude_vpp(self._amplitude_vpp)
        self.set_frequency_hz(self._frequency_hz)

    # -- the SCPI channel -------------------------------------------------------------------

    def _query(self, command: str) -> str:
        import pyvisa

        try:
            with warnings.catch_warnings():  # an answer cut short is a fault, not a warning
                warnings.simplefilter("error", UserWarning)
                return str(self._resource.query(command))
        except UserWarning as exc:
            raise DeviceError(f"field generator: {command!r}: {exc}") from None
        except pyvisa.errors.VisaIOError as exc:
            if exc.error_code == pyvisa.constants.StatusCode.error_timeout:
                raise DeviceTimeout(f"field generator: no answer to {command!r} within "
                                    f"{self._resource.timeout} ms") from None
            raise DeviceError(f"field generator: {command!r} failed: {exc.description}") from None
        except pyvisa.errors.Error as exc:  # a closed or lost session, among others
            raise DeviceError(f"field generator: {command!r} failed: {exc}") from None

    def _write(self, command: str, check: bool = True) -> None:
        import pyvisa

        try:
            self._resource.write(command)
        except pyvisa.errors.VisaIOError as exc:
            raise DeviceError(f"field generator: {command!r} failed: {exc.description}") from None
        except pyvisa.errors.Error as exc:  # a closed or lost session, among others
            raise DeviceError(f"field generator: {command!r} failed: {exc}") from None
        if check:
            self._check_errors(command)

    def _check_errors(self, command: str) -> None:
        answer = self._query(self._dialect.error_query).strip()
        code = answer.split(",", 1)[0].strip()
        try:
            failed = int(code) != 0
        except ValueError:
            failed = True
        if failed:
            raise DeviceError(f"field generator: {command!r} answered {answer!r}")

    def _read_back(self, query: str, pattern: str) -> str:
        answer = self._query(query.format(ch=self._channel))
        match = re.search(pattern, answer)
        if match is None:
            raise DeviceError(f"field generator: {query.format(ch=self._channel)!r} answered "
                              f"{answer!r}, which says no value")
        return match.group(1)

    def _command(self, template: str) -> str:
        return template.format(ch=self._channel, frequency=scpi_number(self._frequency_hz),
                               amplitude=scpi_number(self._amplitude_vpp))

    # -- FieldGenerator ---------------------------------------------------------------------

    def set_output(self, on: bool) -> None:
        d = self._dialect
        with self._lock:
            self._write(d.output.format(ch=self._channel, state=d.output_states[int(on)]))
            if self._output_locked() is not on:
                raise DeviceError(f"field generator: output reads back "
                                  f"{'off' if on else 'on'} after switching it {'on' if on else 'off'}")

    def _output_locked(self) -> bool:
        d = self._dialect
        return self._read_back(d.output_query, d.output_pattern) == d.output_states[1]

    def get_output(self) -> bool:
        with self._lock:
            return self._output_locked()

    def emergency_off(self) -> None:
        """A device clear (ends whatever the instrument was busy with), then output off;
        it does not wait long for a call in progress on another thread."""
        acquired = self._lock.acquire(timeout=_LOCK_WAIT_S)
        try:
            with contextlib.suppress(Exception):  # not every interface has a device clear
                self._resource.clear()
            d = self._dialect
            self._write(d.output.format(ch=self._channel, state=d.output_states[0]), check=False)
        finally:
            if acquired:
                self._lock.release()

    def _set_number(self, template: str, query: str, pattern: str, value: float, what: str) -> None:
        with self._lock:
            self._write(self._command(template))
            read = float(self._read_back(query, pattern))
            if abs(read - value) > 1e-6 * max(abs(value), 1.0):
                raise DeviceError(f"field generator: {what} reads back {read} after setting {value}")

    def set_frequency_hz(self, frequency_hz: float) -> None:
        if not frequency_hz > 0:
            raise ValueError(f"frequency must be positive (got {frequency_hz} Hz)")
        d = self._dialect
        self._frequency_hz = frequency_hz
        self._set_number(d.frequency, d.frequency_query, d.frequency_pattern, frequency_hz, "frequency")

    def set_amplitude_vpp(self, amplitude_vpp: float) -> None:
        if not amplitude_vpp >= 0:
            raise ValueError(f"amplitude must not be negative (got {amplitude_vpp} Vpp)")
        if amplitude_vpp > self.max_amplitude_vpp:
            raise ValueError(f"amplitude {amplitude_vpp} Vpp exceeds the rig's limit "
                             f"{self.max_amplitude_vpp} Vpp")
        d = self._dialect
        self._amplitude_vpp = amplitude_vpp
        self._set_number(d.amplitude, d.amplitude_query, d.amplitude_pattern, amplitude_vpp, "amplitude")

    def close(self) -> None:
        """Output off (best effort) and the resource closed."""
        with contextlib.suppress(Exception):  # closing must not raise over the original fault
            self.emergency_off()
        with contextlib.suppress(Exception):
            self._resource.close()
