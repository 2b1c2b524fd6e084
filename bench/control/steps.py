"""What each kind of step means, written once: on the bench, in the duration model, in synthesis.

One handler per step class (``bench.config.procedure``), found with ``handler_for(step)``:

* ``describe(step)``: one line for the plan table and the live display;
* ``run(engine, step, attempt)``: what the engine does (``bench.control.engine``), through its public API;
* ``duration(model, step)``: the expected bench time (``bench.control.estimate.DurationModel``);
* ``synthesize(synth, step)``: the samples a dry run would record (``bench.sim.synth.Synthesis``).

A new kind of step is a new step class and a new handler here; the engine, ``bench plan``, the
ETA and the synthesis then all know it.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from bench.config.procedure import DutPower, Dwell, SetTemperature, Soak, Stand, Step, TableStop
from bench.control.soak import run_stability_soak
from bench.core.errors import InstrumentError, SafetyTrip
from bench.core.formats import format_duration
from bench.core.states import EventKind

if TYPE_CHECKING:
    from bench.control.engine import Engine
    from bench.control.estimate import DurationModel
    from bench.sim.synth import Synthesis


class StepHandler:
    """The meaning of one step class."""

    step_type: type = object

    def describe(self, step) -> str:
        return step.kind

    def run(self, engine: Engine, step, attempt: int) -> None:
        raise NotImplementedError

    def duration(self, model: DurationModel, step) -> float:
        raise NotImplementedError

    def synthesize(self, synth: Synthesis, step) -> None:
        raise NotImplementedError


REGISTRY: dict[type, StepHandler] = {}


def register(cls: type[StepHandler]) -> type[StepHandler]:
    REGISTRY[cls.step_type] = cls()
    return cls


def handler_for(step: Step) -> StepHandler:
    """The handler of a step; a step class without one is a programming error, said plainly."""
    try:
        return REGISTRY[type(step)]
    except KeyError:
        raise TypeError(f"no step handler registered for {type(step).__name__}") from None


def describe(step: Step) -> str:
    return handler_for(step).describe(step)


@register
class SetTemperatureHandler(StepHandler):
    """Command the chamber setpoint and wait until the air is within tolerance."""

    step_type = SetTemperature

    def describe(self, step: SetTemperature) -> str:
        return f"set chamber to {step.temperature_c:g} °C"

    def run(self, engine: Engine, step: SetTemperature, attempt: int) -> None:
        engine.setpoint = step.temperature_c
        engine.setpoint_reached = False
        engine.chamber.set_setpoint(step.temperature_c)
        start = engine.clock.now()
        while True:
            pv = engine.monitor()
            if pv is not None and abs(pv - step.temperature_c) <= step.tolerance_c:
                break
            if engine.clock.now() - start > step.timeout_s:
                raise SafetyTrip(
                    f"chamber did not reach {step.temperature_c} °C within {step.timeout_s / 60:.0f} min "
                    f"(at {pv} °C): check cooling/heating"
                )
            engine.sleep(engine.monitor_interval)
        engine.setpoint_reached = True
        engine.log(
            EventKind.SETPOINT_REACHED,
            f"chamber at {pv:.2f} °C (setpoint {step.temperature_c} °C)",
            step.index,
            seconds=engine.clock.now() - start,
        )

    def duration(self, model: DurationModel, step: SetTemperature) -> float:
        return model.reach(step.temperature_c, step.tolerance_c, step.timeout_s)

    def synthesize(self, synth: Synthesis, step: SetTemperature) -> None:
        synth.reach(step.temperature_c, step.tolerance_c, step.timeout_s)


@register
class SoakHandler(StepHandler):
    """Hold the temperature: a fixed time, or until a stability or adaptive criterion holds (``bench.control.soak``)."""

    step_type = Soak

    def describe(self, step: Soak) -> str:
        return f"soak at {step.temperature_c:g} °C ({step.mode}" + (
            f", {format_duration(step.duration_s)})" if step.duration_s else ")"
        )

    def run(self, engine: Engine, step: Soak, attempt: int) -> None:
        if step.mode == "fixed":
            seconds = engine.soak_override.pop(step.index, step.duration_s or 0.0)
            if engine.streaming:  # soak.power_dut: the DUT's output during the soak is recorded
                engine.powered_soak(step, attempt, seconds)
            else:
                engine.wait(seconds, "soak")
            return

        run_stability_soak(engine, step)

    def duration(self, model: DurationModel, step: Soak) -> float:
        return model.soak(step)

    def synthesize(self, synth: Synthesis, step: Soak) -> None:
        if step.mode != "fixed":
            raise ValueError("synthesize() supports fixed soaks only; run adaptive soaks through the engine")
        if synth.powered:
            synth.soak(step)
        else:
            synth.advance(step.duration_s or 0.0)


@register
class DutPowerHandler(StepHandler):
    """Power the DUT channels and start the DAQ stream, or stop the stream and power off."""

    step_type = DutPower

    def describe(self, step: DutPower) -> str:
        return f"DUT power {'on' if step.on else 'off'}"

    def run(self, engine: Engine, step: DutPower, attempt: int) -> None:
        if step.on:
            engine.start_stream(step.channels)
            engine.log(
                EventKind.DUT_POWER,
                f"DUT channel(s) {list(step.channels)} powered, streaming at {engine.settings['sample_rate_hz']} Hz",
                step.index,
            )
        else:
            engine.stop_stream()
            engine.daq.power(())
            engine.dut_powered_since = None
            engine.log(EventKind.DUT_POWER, "DUT power off", step.index)

    def duration(self, model: DurationModel, step: DutPower) -> float:
        model.power(step.on)
        return 0.0

    def synthesize(self, synth: Synthesis, step: DutPower) -> None:
        synth.power(step.channels if step.on else ())


@register
class DwellHandler(StepHandler):
    """Run the table at a rate; after the settle, dwell; store the samples from the rate command to the end."""

    step_type = Dwell

    def describe(self, step: Dwell) -> str:
        return f"dwell {step.rate_dps:+g} °/s at {step.temperature_c:g} °C ({format_duration(step.dwell_s)})"

    def run(self, engine: Engine, step: Dwell, attempt: int) -> None:
        if not engine.streaming:
            raise InstrumentError("daq", "dwell requested while the DAQ is not streaming")
        table = engine.table
        t_command = engine.clock.now()
        acc = engine.settings["table"]["acceleration_dps2"]
        if engine.current_rate is None:
            table.servo(True)
            table.set_acceleration(acc)
        table.run(step.rate_dps)
        engine.current_rate = step.rate_dps
        table.wait_at_rate(
            step.rate_dps,
            engine.settings["table"]["rate_tolerance_dps"],
            engine.settings["table"]["at_rate_timeout"],
            engine.sleep,
            engine.clock.now,
            acc,
        )
        t_at_rate = engine.clock.now()
        pv_start = engine.monitor(check_rate=True)
        # the dwell is its scheduled window of the stream, however long the monitor reads took
        t_dwell_start = engine.wait(step.settle_s, "settle", check_rate=True, start=t_at_rate)
        t_end = engine.wait(step.dwell_s, "dwell", check_rate=True, start=t_dwell_start)
        pv_end = engine.monitor(check_rate=True)
        rate_meas = table.rate()
        engine.store_dwell(step, attempt, t_command, t_at_rate, t_dwell_start, t_end, pv_start, pv_end, rate_meas)

    def duration(self, model: DurationModel, step: Dwell) -> float:
        d = model.table_to(step.rate_dps) + step.settle_s + step.dwell_s
        model.advance(d)
        return d

    def synthesize(self, synth: Synthesis, step: Dwell) -> None:
        synth.dwell(step)


@register
class TableStopHandler(StepHandler):
    """Bring the table to rest and wait until it reads zero."""

    step_type = TableStop

    def describe(self, step: TableStop) -> str:
        return "stop the table"

    def run(self, engine: Engine, step: TableStop, attempt: int) -> None:
        engine.table.stop()
        acc = engine.settings["table"]["acceleration_dps2"]
        engine.table.wait_at_rate(
            0.0,
            engine.settings["table"]["rate_tolerance_dps"],
            engine.settings["table"]["at_rate_timeout"],
            engine.sleep,
            engine.clock.now,
            acc,
        )
        engine.current_rate = 0.0

    def duration(self, model: DurationModel, step: TableStop) -> float:
        d = model.table_to(0.0)
        model.advance(d)
        return d

    def synthesize(self, synth: Synthesis, step: TableStop) -> None:
        synth.table_to(0.0)


@register
class StandHandler(StepHandler):
    """Wait (the chamber holds its setpoint, the DUT is unpowered)."""

    step_type = Stand

    def describe(self, step: Stand) -> str:
        return f"stand {format_duration(step.duration_s)}"

    def run(self, engine: Engine, step: Stand, attempt: int) -> None:
        engine.wait(step.duration_s, "stand")

    def duration(self, model: DurationModel, step: Stand) -> float:
        model.advance(step.duration_s)
        return step.duration_s

    def synthesize(self, synth: Synthesis, step: Stand) -> None:
        synth.advance(step.duration_s)
