"""``gyro.plant`` of a sim config: its schema (each part's parameters with their ranges), the validated
mapping turned into a ``PlantConfig`` with defaults filled, and the checks across parameters."""

from __future__ import annotations

from dataclasses import dataclass, field

from bench.core.schema import F, Schema
from bench.physics.plant.parts import NETWORK, PARTS, PlantPart


@dataclass
class PlantConfig:
    """``gyro.plant`` of a sim config: which parts are on, with their parameters (defaults filled)."""

    enabled: bool = False
    network: dict[str, float] = field(default_factory=NETWORK.defaults)
    parts: dict[str, dict[str, float]] = field(default_factory=dict)

    def to_dict(self) -> dict:
        out: dict = {"enabled": self.enabled, "network": dict(self.network)}
        out.update({k: dict(v) for k, v in self.parts.items()})
        return out


def plant_schema():
    """The schema of ``gyro.plant`` (each parameter with its range, so errors name key and range)."""

    def part_schema(part: PlantPart) -> Schema:
        return Schema(
            {p.name: F("float", min=p.min, max=p.max, unit=p.unit, doc=p.doc, filled=p.default) for p in part.params},
            name=f"{part.name} parameters",
        )

    fields = {"enabled": F("bool", default=None, doc="on when any part or network parameter is given")}
    fields["network"] = F(part_schema(NETWORK), doc=NETWORK.physics)
    fields.update({name: F(part_schema(p), doc=p.physics) for name, p in PARTS.items()})
    return Schema(fields, name="gyro.plant")


def plant_config_from_dict(data: dict | None) -> PlantConfig:
    """A validated ``gyro.plant`` mapping → PlantConfig. A part is on when any parameter is given."""
    data = data or {}
    parts = {}
    for name, part in PARTS.items():
        given = {k: v for k, v in (data.get(name) or {}).items() if v is not None and not str(k).startswith("_")}
        if given:
            parts[name] = {**part.defaults(), **{k: float(v) for k, v in given.items()}}
    net_given = {k: float(v) for k, v in (data.get("network") or {}).items() if v is not None}
    enabled = data.get("enabled")
    on = bool(parts or net_given) if enabled is None else bool(enabled)
    return PlantConfig(on, {**NETWORK.defaults(), **net_given}, parts if on else {})


def check_plant(cfg: PlantConfig) -> str | None:
    """Cross-parameter checks the per-key ranges cannot express (None when fine)."""
    o = cfg.parts.get("output_stage")
    if o and not o["knee_mv"] < o["soft_limit_mv"]:
        return "output_stage.knee_mv must be below output_stage.soft_limit_mv"
    if o and not o["rail_low_mv"] < o["rail_high_mv"]:
        return "output_stage.rail_low_mv must be below output_stage.rail_high_mv"
    f = cfg.parts.get("flicker")
    if f and not f["tau_min_s"] * 10 <= f["tau_max_s"]:
        return "flicker.tau_max_s must be at least 10 × flicker.tau_min_s"
    return None
