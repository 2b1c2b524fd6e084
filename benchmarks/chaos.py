"""The chaos run on the full paper campaign (issue 6): faults of every kind, 3 kill -9, resumed each time.

Not part of `make test` (tests/test_chaos.py runs the same harness on a campaign CI can afford).
Usage: python benchmarks/chaos.py [fault_rate_per_h]
"""

from __future__ import annotations

import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from tests.chaos_harness import run_chaos  # noqa: E402


def main() -> None:
    rate = float(sys.argv[1]) if len(sys.argv) > 1 else 3.0
    with tempfile.TemporaryDirectory() as d:
        r = run_chaos(
            Path(d), (ROOT / "procedures" / "paper-2014.yaml").read_text(), seed=11, fault_rate=rate, time_scale=6000.0
        )
    print("\n".join(r.lines()))
    ok = (
        r.status == "completed"
        and r.kills >= 3
        and r.dwells == r.dwells_expected
        and r.samples_lost_from_store == 0
        and not r.unsafe_after_abort
        and r.coefficient_z_max < 4
    )
    print("chaos run:", "PASSED" if ok else "FAILED")


if __name__ == "__main__":
    main()
