# pyvisa-sim definitions of the function generators that hardware/visa.py speaks to.
# Each test copies this file first: pyvisa-sim keeps an instrument's state for the whole
# process, across resource managers, per definition file.
spec: "1.1"
devices:
  keysight 33522B:
    eom:
      TCPIP INSTR: {q: "\n", r: "\n"}
      USB INSTR: {q: "\n", r: "\n"}
    error:
      error_queue:
        - q: "SYST:ERR?"
          default: '+0,"No error"'
          command_error: '-113,"Undefined header"'
    dialogues:
      - q: "*IDN?"
        r: "Keysight Technologies,33522B,MY52400001,4.00-1.19-2.00-58-00"
      - q: "*CLS"
      - q: "SOUR1:FUNC SIN"
      - q: "SOUR1:VOLT:UNIT VPP"
      - q: "OUTP1:LOAD INF"
    properties:
      output:
        default: 0
        getter: {q: "OUTP1?", r: "{:d}"}
        setter: {q: "OUTP1 {:d}"}
        specs: {valid: [0, 1], type: int}
      frequency:
        default: 1000.0
        getter: {q: "SOUR1:FREQ?", r: "{:+.14E}"}
        setter: {q: "SOUR1:FREQ {:g}"}
        specs: {min: 1.0e-6, max: 3.0e+7, type: float}
      amplitude:
        default: 0.1
        getter: {q: "SOUR1:VOLT?", r: "{:+.14E}"}
        setter: {q: "SOUR1:VOLT {:g}"}
        specs: {min: 1.0e-3, max: 10.0, type: float}

  # the 33600A family takes 20 Vpp into high impedance; a 30 Vpp rig needs an amplifier
  siglent SDG2042X:
    eom:
      TCPIP INSTR: {q: "\n", r: "\n"}
      USB INSTR: {q: "\n", r: "\n"}
    error:
      error_queue:
        - q: "SYST:ERR?"
          default: '0, No error'
          command_error: '-113, Undefined header'
    dialogues:
      - q: "*IDN?"
        r: "Siglent Technologies,SDG2042X,SDG2XCAQ1R0001,2.01.01.35R3"
      - q: "*CLS"
    properties:
      output:
        default: "OFF"
        getter: {q: "C1:OUTP?", r: "C1:OUTP {:s},LOAD,HZ,PLRT,NOR"}
        setter: {q: "C1:OUTP {:s}"}
        specs: {valid: ["ON", "OFF"], type: str}
      basic_wave:
        default: "WVTP,SINE,FRQ,1000HZ,AMP,4V"
        getter: {q: "C1:BSWV?", r: "C1:BSWV {:s}"}
        setter: {q: "C1:BSWV {:s}"}
        specs: {type: str}

  # answers *IDN? but refuses the load command: an instrument that answers an error
  keysight 33522B without load:
    eom:
      TCPIP INSTR: {q: "\n", r: "\n"}
    error:
      error_queue:
        - q: "SYST:ERR?"
          default: '+0,"No error"'
          command_error: '-113,"Undefined header"'
    dialogues:
      - q: "*IDN?"
        r: "Keysight Technologies,33522B,MY52400002,4.00-1.19-2.00-58-00"
      - q: "*CLS"
      - q: "SOUR1:FUNC SIN"
      - q: "SOUR1:VOLT:UNIT VPP"
    properties:
      output:
        default: 0
        getter: {q: "OUTP1?", r: "{:d}"}
        setter: {q: "OUTP1 {:d}"}
        specs: {valid: [0, 1], type: int}

  # never answers: every query times out
  silent:
    eom:
      TCPIP INSTR: {q: "\n", r: "\n"}
    dialogues:
      - q: "*IDN?"

resources:
  TCPIP0::192.0.2.10::INSTR: {device: keysight 33522B}
  TCPIP0::192.0.2.11::INSTR: {device: siglent SDG2042X}
  TCPIP0::192.0.2.12::INSTR: {device: keysight 33522B without load}
  TCPIP0::192.0.2.13::INSTR: {device: silent}
