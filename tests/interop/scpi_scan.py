"""Read a scanning DMM the way any lab script does: plain pyvisa, written from the Keysight
34970A/DAQ970A programming manual only (no gyrobench imports).

    python tests/interop/scpi_scan.py TCPIP::127.0.0.1::5025::SOCKET [channels] [sweeps]

Identifies the instrument, configures DC volts on the channels, scans them on the timer and
prints each reading with its time stamp and channel. Exits 1 if the instrument reports an error.
"""

import sys
import time

import pyvisa


def main() -> int:
    resource = sys.argv[1]
    channels = sys.argv[2] if len(sys.argv) > 2 else "101,102"
    sweeps = int(sys.argv[3]) if len(sys.argv) > 3 else 5
    n_channels = len(channels.split(","))
    rm = pyvisa.ResourceManager("@py")
    dmm = rm.open_resource(resource, read_termination="\n", write_termination="\n", timeout=5000)
    try:
        print(dmm.query("*IDN?").strip())
        dmm.write("*RST")
        dmm.write("*CLS")
        dmm.write(f"CONF:VOLT:DC 10,(@{channels})")
        dmm.write(f"ROUT:SCAN (@{channels})")
        dmm.write("FORM:READ:TIME ON")
        dmm.write("FORM:READ:TIME:TYPE REL")
        dmm.write("FORM:READ:CHAN ON")
        dmm.write("TRIG:SOUR TIM")
        dmm.write("TRIG:TIM 0.1")
        dmm.write(f"TRIG:COUN {sweeps}")
        dmm.write("INIT")
        expected = sweeps * n_channels
        deadline = time.monotonic() + 30.0
        while int(dmm.query("DATA:POIN?")) < expected:
            if time.monotonic() > deadline:
                print("time-out waiting for the scan", file=sys.stderr)
                return 1
            time.sleep(0.05)
        fields = dmm.query("FETC?").strip().split(",")
        for i in range(0, len(fields), 3):
            value, stamp, channel = float(fields[i]), float(fields[i + 1]), int(fields[i + 2])
            print(f"{channel} {stamp:9.3f} s {value:+.6f} V")
        error = dmm.query("SYST:ERR?").strip()
        print(error)
        return 0 if error.startswith("+0") else 1
    finally:
        dmm.close()


if __name__ == "__main__":
    sys.exit(main())
