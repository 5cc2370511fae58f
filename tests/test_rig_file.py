"""Rig files: the shipped ones load, and a bad one is one line naming key and fault."""

from __future__ import annotations

from pathlib import Path

import pytest

from hardware.rig_file import RigFileError, load_rig_file
from tests.conftest import oemtwin

RIGS = Path(__file__).resolve().parent.parent / "rigs"


@pytest.mark.parametrize("path", sorted(RIGS.glob("*.toml")), ids=lambda p: p.stem)
def test_shipped_rig_files_load(path: Path) -> None:
    rig = load_rig_file(path)
    assert rig.name == path.stem


def _write(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "rig.toml"
    path.write_text(text)
    return path


@pytest.mark.parametrize(("text", "says"), [
    ('name = "x"\nscenario = "smoke"\n[feild]\n', "feild: unknown key; did you mean 'field'?"),
    ('name = "x"\nscenario = "smoke"\n[field]\namplitude_vpp = 40.0\n',
     "amplitude_vpp 40.0 exceeds max_amplitude_vpp 30.0"),
    ('name = "x"\nscenario = "smoke"\n[devices]\nstage = "micromanager"\n',
     "no [micromanager] section"),
    (('name = "x"\nscenario = "smoke"\n[devices]\nstage = "micromanager"\n[micromanager]\n'
     'config = "demo"\n'), "needs limits.stage_box_um"),
    (('name = "x"\nscenario = "smoke"\n[devices]\ncamera = "micromanager"\n[micromanager]\n'
     'config = "lab.cfg"\n'), "micromanager.config: no such file"),
    ('name = "x"\nscenario = "smoke"\n[devices]\nfield = "visa"\n', "no [field.visa] section"),
    ('name = "x"\nscenario = "smoke"\n[limits]\nstage_box_um = [0.0, 0.0, -1.0, 5.0]\n', "is empty"),
    ('name = "x"\nscenario = "smoke"\n[devices]\nfield = "gpib"\n', "devices.field"),
])
def test_a_bad_rig_file_is_one_line_naming_what_is_wrong(tmp_path: Path, text: str, says: str) -> None:
    with pytest.raises(RigFileError) as error:
        load_rig_file(_write(tmp_path, text))
    message = str(error.value)
    assert says in message and "\n" not in message and str(tmp_path / "rig.toml") in message


def test_check_rig_on_a_bad_rig_file_exits_2_with_one_line_and_opens_nothing(tmp_path: Path) -> None:
    path = _write(tmp_path, 'name = "x"\nscenario = "smoke"\n[field]\namplitude_vpp = 40.0\n')
    done = oemtwin("check-rig", path, timeout=120)
    assert done.returncode == 2
    assert done.stderr.count("\n") == 1 and "Traceback" not in done.stderr
    assert done.stdout == ""  # no device table: nothing was opened
