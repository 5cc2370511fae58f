"""The PyVISA function generator on pyvisa-sim: both dialects, read-back, the error queue,
timeouts, the amplitude limit; each test on its own copy of the definitions (pyvisa-sim
keeps an instrument's state per definition file for the whole process)."""

from __future__ import annotations

import shutil
import time
from pathlib import Path

import pytest

from hardware.conformance import check_field_generator
from hardware.interfaces import DeviceError, DeviceTimeout
from hardware.visa import VisaFieldGenerator, scpi_number

DEFINITIONS = Path(__file__).resolve().parent / "visa" / "function_generators.yaml"
KEYSIGHT, SIGLENT, REFUSES_LOAD, SILENT = (f"TCPIP0::192.0.2.{n}::INSTR" for n in (10, 11, 12, 13))


@pytest.fixture
def library(tmp_path: Path) -> str:
    shutil.copy(DEFINITIONS, tmp_path / "generators.yaml")
    return f"{tmp_path / 'generators.yaml'}@sim"


def _open(library: str, resource: str, dialect: str, **settings: float) -> VisaFieldGenerator:
    values = {"max_amplitude_vpp": 10.0, "frequency_hz": 3e4, "amplitude_vpp": 5.0, **settings}
    return VisaFieldGenerator.open(resource, dialect, library=library, timeout_ms=300, **values)


@pytest.mark.parametrize(("resource", "dialect"), [(KEYSIGHT, "keysight-33500"), (SIGLENT, "siglent-sdg")])
def test_each_dialect_opens_off_and_keeps_every_promise(library: str, resource: str, dialect: str) -> None:
    field = _open(library, resource, dialect)
    try:
        assert field.get_output() is False
        assert check_field_generator(field) == []
        assert field.get_output() is False
        field.set_frequency_hz(1.0e5)
        field.set_amplitude_vpp(2.5)
        answer = field._query("SOUR1:FREQ?" if dialect.startswith("keysight") else "C1:BSWV?")
        assert "1.000000E+05" in answer or float(answer) == 1.0e5
    finally:
        field.close()


def test_numbers_are_written_as_scpi_takes_them() -> None:
    assert scpi_number(1e5) == "1.000000E+05" and scpi_number(30.0) == "3.000000E+01"


def test_an_amplitude_above_the_rigs_limit_is_refused_before_anything_is_sent(library: str) -> None:
    field = _open(library, KEYSIGHT, "keysight-33500")
    try:
        with pytest.raises(ValueError, match="exceeds the rig's limit 10.0 Vpp"):
            field.set_amplitude_vpp(12.0)
        assert float(field._query("SOUR1:VOLT?")) == 5.0
    finally:
        field.close()


def test_an_instrument_that_answers_an_error_is_a_device_error_naming_command_and_answer(library: str) -> None:
    with pytest.raises(DeviceError, match=r"'OUTP1:LOAD INF' answered '-113,\"Undefined header\"'"):
        _open(library, REFUSES_LOAD, "keysight-33500")


def test_a_silent_instrument_times_out_within_its_timeout(library: str) -> None:
    started = time.perf_counter()
    with pytest.raises(DeviceTimeout, match=r"no answer to '\*IDN\?' within 300 ms"):
        _open(library, SILENT, "keysight-33500")
    assert time.perf_counter() - started < 5.0


def test_another_instrument_than_the_dialect_says_is_refused(library: str) -> None:
    with pytest.raises(DeviceError, match="not a keysight-33500 instrument"):
        _open(library, SIGLENT, "keysight-33500")


def test_a_lost_session_is_a_device_error(library: str) -> None:
    field = _open(library, KEYSIGHT, "keysight-33500")
    field._resource.close()
    with pytest.raises(DeviceError, match="'OUTP1\\?' failed"):
        field.get_output()


def test_an_instrument_lost_mid_run_trips_the_interlock(tmp_path: Path, monkeypatch) -> None:
    import threading

    import hardware.rig
    import twin.run
    from hardware.rig_file import load_rig_file
    from scenarios import load_scenario

    shutil.copy(DEFINITIONS, tmp_path / "generators.yaml")
    text = (DEFINITIONS.parent.parent.parent / "rigs" / "visa-sim-keysight.toml").read_text()
    (tmp_path / "rig.toml").write_text(text.replace("../tests/visa/function_generators.yaml",
                                                    "generators.yaml"))
    opened = []

    def capture(*args, **kwargs):
        rig = hardware.rig.open_rig(*args, **kwargs)
        opened.append(rig)
        def lose_it_once_the_field_is_on() -> None:  # whatever set-up costs on a cold cache
            deadline = time.monotonic() + 120.0
            while not rig.twin.field.get_output() and time.monotonic() < deadline:
                time.sleep(0.05)
            time.sleep(1.0)
            rig.field._instrument._resource.close()

        threading.Thread(target=lose_it_once_the_field_is_on, daemon=True).start()
        return rig

    monkeypatch.setattr(twin.run, "open_rig", capture)
    scenario = load_scenario("smoke")
    # the fault under test, not the lag bound that a loaded test machine may cross first
    scenario = scenario.model_copy(update={"realtime": scenario.realtime.model_copy(
        update={"max_lag_periods": 1e5})})
    record = twin.run.run_scenario(scenario, 0, tmp_path / "run", realtime=True,
                                   time_limit_s=120.0, rig_file=load_rig_file(tmp_path / "rig.toml"))
    assert record["aborted"]["cause"] in ("device_error", "field_mismatch")
    assert "field generator" in record["aborted"]["detail"]
    assert record["rig"]["field"]["dialect"] == "keysight-33500"
    assert opened[0].twin is not None and opened[0].twin.field.get_output() is False
