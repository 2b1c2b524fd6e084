"""One count of faults, lost frames, interlock trips and redos: summary, live panel and `bench status` agree."""

from __future__ import annotations

import json

import pytest

from bench.cli import main
from bench.cli.display import ending_lines, run_counts
from drivers.faults import FaultEvent
from tests.test_engine import SMOKE, run_smoke


def _lost_frames_then_chamber_unplugged(engine, sim):
    # the first dwell (from about 450 s) loses 40 frames and is measured again; the chamber then goes
    # silent for good, and the comm-loss interlock aborts the run
    sim.faults.events += [FaultEvent("lost_frames", 460.0, None, 40), FaultEvent("unplugged_chamber", 700.0, 1e9)]
    sim.faults.events.sort(key=lambda e: e.at_s)


@pytest.mark.slow
def test_a_comm_loss_trip_is_one_event_and_summary_live_panel_and_status_agree(tmp_path, capsys):
    status, store, _, engine = run_smoke(
        tmp_path, "c", before=_lost_frames_then_chamber_unplugged, settings={"interlocks": {"comm_loss": 30.0}}
    )
    try:
        assert "comm loss: chamber" in store.meta("status_message")
        trips = [e for e in store.events() if e["kind"] == "interlock"]
        assert len(trips) == 1 and trips[0]["context"]["interlock"] == "comm_loss"  # one trip, one event
        counts = run_counts(store)
        assert counts["interlock trips"] == 1
        assert counts["lost frames"] >= 40 and counts["faults"] >= 1 and counts["steps redone"] >= 1
        # the live panel's counters
        assert (engine.progress.faults, engine.progress.lost_frames, engine.progress.interlock_trips) == (
            counts["faults"],
            counts["lost frames"],
            counts["interlock trips"],
        )
        # the end-of-run summary's line
        summary = dict(ending_lines(engine.safe_outcome, status, "", store.dir, counts))["run so far"]
        assert summary == (
            f"{counts['faults']} faults, {counts['lost frames']} lost frames, "
            f"1 interlock trips, {counts['steps redone']} steps redone"
        )
        store.set_meta("procedure_text", SMOKE.read_text())  # what `bench run` keeps, for `bench status`
    finally:
        store.close()
    capsys.readouterr()
    main(["status", str(tmp_path / "c"), "--json"])  # exits 3: the silent chamber's safe setpoint was not read back
    info = json.loads(capsys.readouterr().out)
    assert info["stored_status"] == status
    assert (info["faults"], info["lost_frames"], info["interlock_trips"], info["redos"]) == (
        counts["faults"],
        counts["lost frames"],
        counts["interlock trips"],
        counts["steps redone"],
    )


def test_a_table_refusing_motion_after_its_watchdog_tripped_says_the_watchdog_tripped(sim):
    """A controller silent past the table's watchdog (a frozen controller): the refusal names the watchdog."""
    import pytest

    from bench.core.errors import ProtocolError
    from drivers.ratetable.driver import RateTableDriver

    drv = RateTableDriver(sim.table.path).open()
    drv.identify()
    try:
        drv.servo(True)
        drv.set_watchdog(90.0)
        drv.run(10.0)
        sim.clock.advance(100.0)  # nothing sent for longer than the watchdog: servo off, watchdog bit latched
        assert drv.status()["watchdog_tripped"] and not drv.status()["servo_on"]
        with pytest.raises(ProtocolError, match="watchdog tripped") as exc:
            drv.run(20.0)
        assert "servo off" in str(exc.value)  # the table's own reply is kept
        drv.clear_fault()
        drv.servo(True)
        drv.run(0.0)  # once cleared, an ordinary refusal names no watchdog
        drv.servo(False)
        with pytest.raises(ProtocolError) as plain:
            drv.run(5.0)
        assert "watchdog" not in str(plain.value)
    finally:
        drv.close()
