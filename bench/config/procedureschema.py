"""What a procedure may say: its schema (each key's type, unit, default and range).

Every quantity carries its unit in the key (``_c``, ``_dps``) or in the value (durations: ``'5 min'``);
see docs/procedure-format.md. ``bench.config.procedure`` validates a file through it and adds the checks
that span keys."""

from __future__ import annotations

from bench.config.dutslots import DUT_ITEM, MAX_CHANNELS
from bench.config.spec import SPEC_SCHEMA
from bench.core.schema import F, ListOf, OneOf, Schema

RANGE = Schema(
    {"start": F("float", required=True), "stop": F("float", required=True), "step": F("float", required=True)},
    name="range (start, stop, step)",
)


def _values_field(unit_doc: str, required: bool = True) -> F:
    return F(
        OneOf([F(ListOf(F("float"), min_len=1)), F(Schema({"range": F(RANGE, required=True)}, name="range"))]),
        required=required,
        doc=unit_doc,
    )


SOAK = Schema(
    {
        "mode": F("str", default="fixed", choices=("fixed", "stable", "adaptive")),
        "duration": F("duration", default=None, min=0, doc="fixed soak time"),
        "signal": F(
            "str",
            default="dut",
            choices=("dut", "chamber"),
            doc="what the stability criterion watches (dut powers the DUT during the soak)",
        ),
        "band_c": F("float", default=0.1, min=0.001, max=10),
        "slope_c_per_min": F("float", default=0.005, min=1e-5, max=10),
        "window": F("duration", default=600.0, min=10),
        "min": F("duration", default=600.0, min=0),
        "max": F("duration", default=10800.0, min=60, doc="time-out of the stability criterion"),
        "residual_c": F("float", default=0.05, min=0.001, max=10, doc="adaptive: predicted residual error bound"),
        "on_timeout": F("str", default="continue", choices=("continue", "abort")),
        "power_dut": F(
            "bool",
            default=False,
            doc="fixed soak: power the DUT before the soak (its warm-up and "
            "self-heating are over when the sweep starts); its output "
            "during the soak is recorded",
        ),
    },
    name="soak",
)

SWEEP = Schema(
    {
        "rates_dps": _values_field("°/s"),
        "settle": F("duration", default=30.0, min=0),
        "dwell": F("duration", required=True, min=1),
        "record": F("bool", default=True),
    },
    name="sweep",
)

STAGE = Schema(
    {
        "temperature_c": F("float", required=True),
        "soak": F(SOAK, default=None),
        "sweep": F(SWEEP, default=None),
        "stand": F("duration", default=None, min=0),
        "record": F("bool", default=None),
    },
    name="stage",
)

PROCEDURE_SCHEMA = Schema(
    {
        "procedure": F("str", required=True, doc="a name"),
        "description": F("str", default=""),
        "sample_rate_hz": F("int", default=10, min=1, max=1000),
        "dut": F(
            Schema(
                {
                    "channels": F(
                        ListOf(DUT_ITEM, min_len=1, max_len=MAX_CHANNELS),
                        default=lambda: [1],
                        doc="DUT channels, each a channel number or {channel: N, serial: ID}",
                    )
                },
                name="dut",
            )
        ),
        "table": F(
            Schema(
                {
                    "acceleration_dps2": F("float", default=10.0, min=0.01),
                    "rate_tolerance_dps": F("float", default=0.05, min=1e-4, max=10),
                    "at_rate_timeout": F("duration", default=120.0, min=1),
                },
                name="table",
            )
        ),
        "chamber": F(
            Schema(
                {
                    "tolerance_c": F("float", default=0.5, min=0.01, max=10),
                    "reach_timeout": F("duration", default=14400.0, min=60),
                },
                name="chamber",
            )
        ),
        "temperatures_c": _values_field("°C", required=False),
        "soak": F(SOAK),
        "sweep": F(SWEEP, required=True),
        "after_sweep": F(Schema({"stand": F("duration", default=0.0, min=0)}, name="after_sweep")),
        "stages": F(ListOf(F(STAGE)), default=None, doc="per-temperature overrides, replaces temperatures_c"),
        "return_to_c": F("float", default=None, doc="a final reference temperature"),
        "spec": F(SPEC_SCHEMA, default=None, doc="the DUT's acceptance limits (docs/report.md)"),
        "policy": F(
            Schema(
                {
                    "max_lost_frames_per_dwell": F("int", default=5, min=0),
                    "remeasure_attempts": F("int", default=2, min=0, max=10),
                    "interlock_action": F("str", default="abort", choices=("abort", "pause")),
                    "pause_timeout": F("duration", default=3600.0, min=1),
                },
                name="policy",
            )
        ),
        "interlocks": F(
            Schema(
                {
                    "chamber_deviation_c": F("float", default=5.0, min=0.1, doc="after the setpoint was reached"),
                    "table_rate_deviation_dps": F("float", default=0.5, min=0.001),
                    "dut_temp_min_c": F("float", default=-45.0),
                    "dut_temp_max_c": F("float", default=90.0),
                    "comm_loss": F("duration", default=120.0, min=1),
                },
                name="interlocks",
            )
        ),
    },
    name="procedure",
)
