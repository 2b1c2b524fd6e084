"""The bench's states as enums: run statuses, operator requests, interlock actions, event kinds.

Each value is the string the run store has always held, so stores written before these enums
existed still read, and ``RunStatus(store.meta("status"))`` works on any of them. The members are
``str`` subclasses: they compare equal to their value and go into SQLite and JSON unchanged.
"""

from __future__ import annotations

from enum import StrEnum


class RunStatus(StrEnum):
    """The ``status`` of a run store (meta key ``status``)."""

    RUNNING = "running"  # a controller is (or was, until it died) driving the run
    COMPLETED = "completed"
    STOPPED = "stopped"  # stop request: the current dwell finished, then the safe state
    ABORTED = "aborted"  # abort request, signal or interlock: safe state at once
    FAILED = "failed"  # an instrument error or an engine bug
    CRASHED = "crashed"  # the controller died; the guardian applied the safe state
    UNSAFE = "unsafe"  # alarm: the safe state was not verified by read-back; the guardian keeps trying
    NOT_STARTED = "not_started"  # refused before the engine started (an instrument unreachable, a bad config)


class Request(StrEnum):
    """What an operator (signal, UI) asks of a running engine."""

    STOP = "stop"  # finish the current dwell, then go safe
    ABORT = "abort"  # go safe at once
    PAUSE = "pause"  # hold between steps; the chamber keeps regulating


class InterlockAction(StrEnum):
    """What a tripped interlock does to the run."""

    ABORT = "abort"  # safe state, run aborted
    PAUSE = "pause"  # hold (bounded by policy.pause_timeout) until the condition clears, then redo the step
    REDO = "redo"  # measure the current step again at once


class Phase(StrEnum):
    """What the live display shows as the engine's state (a run status once it has ended)."""

    STARTING = "starting"
    RUNNING = "running"
    PAUSED = "paused"
    HELD = "held"  # an interlock holds the run until its condition clears


class EventKind(StrEnum):
    """The ``kind`` of a run-store event."""

    RUN_START = "run_start"
    RESUME = "resume"  # the engine continues a run, or a pause ended
    RESUME_REQUEST = "resume_request"
    RESOAK = "resoak"
    STEP_START = "step_start"
    STEP_END = "step_end"
    SETPOINT_REACHED = "setpoint_reached"
    SOAK_END = "soak_end"
    DUT_POWER = "dut_power"
    REDO = "redo"
    REMEASURE = "remeasure"
    FAULT = "fault"  # a transient communication fault, retried by the driver
    COMM_LOSS = "comm_loss"
    COMM_RESTORED = "comm_restored"
    INTERLOCK = "interlock"
    INTERLOCK_CLEAR = "interlock_clear"
    PAUSE = "pause"
    ERROR = "error"
    SAFE_STATE = "safe_state"
    GUARDIAN = "guardian"
    GUARDIAN_SAFE_STATE = "guardian_safe_state"
    SAFE_STATE_ALARM = "safe_state_alarm"  # the bench is not verified safe: a person must see it
    STALE_LOCK = "stale_lock"  # a lock record left by a holder that died, reported and not trusted
    KNOWN_STATE = (
        "known_state"  # at the engine's start: an instrument found as a dead controller left it, brought to rest
    )
    SIM_STATE = "sim_state"
    STORE_DAMAGE = "store_damage"  # committed dwells found missing (their -wal file was lost); measured again
