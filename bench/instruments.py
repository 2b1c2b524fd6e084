"""The bench's instruments as one object, opened from a validated bench config."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

from bench.clock import Clock
from bench.errors import BenchError
from drivers.chamber.driver import ChamberDriver
from drivers.daq.driver import DaqDriver
from drivers.ratetable.driver import RateTableDriver


@dataclass
class Instruments:
    chamber: ChamberDriver
    table: RateTableDriver
    daq: DaqDriver

    def close(self) -> None:
        for inst in (self.daq, self.table, self.chamber):
            try:
                inst.close()
            except Exception:
                pass


def open_instruments(bench: dict, clock: Clock, on_fault: Callable[[str, str], None]) -> Instruments:
    """Open the three drivers named in a (validated) bench config."""
    from bench.physics import AdcSpec, TempSensorSpec

    c = bench["chamber"]
    chamber = ChamberDriver(c["map"], transport=c["transport"], host=c["host"], port=c["port"], unit=c["unit"],
                            baudrate=c["baudrate"], parity=c["parity"], stopbits=c["stopbits"], timeout_s=c["timeout"],
                            retries=c["retries"], backoff=clock.sleep, on_fault=on_fault)
    t = bench["rate_table"]
    table = RateTableDriver(t["port"], baudrate=t["baudrate"], timeout_s=t["timeout"], retries=t["retries"],
                            max_rate_dps=t["max_rate_dps"], max_accel_dps2=t["max_accel_dps2"], backoff=clock.sleep,
                            on_fault=on_fault)
    d = bench["daq"]
    daq = DaqDriver(d["port"], baudrate=d["baudrate"], timeout_s=d["timeout"], retries=d["retries"],
                    adc=AdcSpec(d["adc_full_scale_mv"]), sensor=TempSensorSpec(d["temp_offset_mv"], d["temp_slope_mv_per_c"]))
    opened = []
    try:
        for inst in (chamber, table, daq):
            inst.open()
            opened.append(inst)
    except BenchError:
        for inst in opened:
            inst.close()
        raise
    return Instruments(chamber, table, daq)
