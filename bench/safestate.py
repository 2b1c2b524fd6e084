"""The safe state, shared by the engine and the guardian: table stopped, DUT unpowered, chamber safe."""

from __future__ import annotations

from typing import Callable

from bench.instruments import Instruments

SAFE_ATTEMPTS = 5  # tries of each safe-state action (each with the driver's own retries)
SAFE_RETRY_S = 2.0  # bench seconds between them, growing


def apply_safe_state(inst: Instruments, bench: dict, settings: dict, sleep: Callable[[float], None],
                     now: Callable[[], float]) -> dict[str, str]:
    """The safe state, shared by the engine and the guardian: every action is tried whatever fails.

    The table is waited on (bounded) until it reads zero after STO, so 'stopped' is true, not hoped.
    """
    safe_sp = bench["chamber"]["safe_setpoint_c"]
    acc = settings["table"]["acceleration_dps2"]

    def table_at_rest() -> None:
        sleep(abs(inst.table.rate()) / acc if acc else 0.0)
        inst.table.wait_at_rest(settings["table"]["rate_tolerance_dps"], 300.0, sleep, now)

    actions = [
        ("table stop", lambda: inst.table.stop()),
        ("table at rest", table_at_rest),
        ("table servo off", lambda: inst.table.servo(False)),
        ("DAQ stream stop", lambda: inst.daq.stop()),
        ("DUT power off", lambda: inst.daq.set_power(False, False)),
        ("chamber to safe setpoint", lambda: inst.chamber.stop(safe_sp)),
    ]
    results = {}
    for name, action in actions:
        # each action is retried beyond the driver's own retries: the safe state is worth persisting for
        for attempt in range(SAFE_ATTEMPTS):
            try:
                action()
                results[name] = "ok" if attempt == 0 else f"ok after {attempt + 1} attempts"
                break
            except Exception as exc:  # keep going: the other instruments must still be made safe
                results[name] = f"FAILED: {exc}"
                sleep(SAFE_RETRY_S * (attempt + 1))
    return results
