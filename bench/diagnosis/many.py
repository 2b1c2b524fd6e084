"""Many DUTs of one recording: read once, split once, each DUT diagnosed (in worker processes).

The recording is read once (`bench.data.fixture.duts_recording`) and split by DUT once (`split_by_dut`:
the rows of a DUT are one contiguous run when the recording is sorted by DUT, as a run store's and
`bench export`'s are, so each DUT's columns are views, not copies). The DUTs are then diagnosed in
processes forked from the one that holds the recording, so no worker reads or receives it again.
"""

from __future__ import annotations

import numpy as np

from bench.data.recording import Recording

_SHARED: dict = {}  # set in the parent before the workers fork: {"parts": {channel: Recording}, "model": ...}


def split_by_dut(rec: Recording, channels: list[int] | None = None) -> dict[int, Recording]:
    """Each DUT's recording (``channels``: those only), in one pass over the ``dut`` column."""
    if "dut" not in rec.columns:
        return dict.fromkeys(channels or [1], rec)
    dut = rec.columns["dut"]
    wanted = channels if channels is not None else rec.duts()
    if len(dut) and np.all(dut[1:] >= dut[:-1]):  # sorted by DUT: slices
        out = {}
        for c in wanted:
            lo, hi = np.searchsorted(dut, c, "left"), np.searchsorted(dut, c, "right")
            out[c] = Recording({k: v[lo:hi] for k, v in rec.columns.items()}, rec.source, rec.sample_rate_hz)
        return out
    order = np.argsort(dut, kind="stable")
    return split_by_dut(
        Recording({k: v[order] for k, v in rec.columns.items()}, rec.source, rec.sample_rate_hz), wanted
    )


def diagnose_shared(channel: int) -> dict:
    """Worker: the diagnosis of one DUT of the shared recording, without what only plots need."""
    # lazy: a cycle with diagnose.py (its diagnose_path splits by DUT here) until diagnosis/ is split
    from bench.diagnosis.diagnose import diagnose_recording

    result = diagnose_recording(_SHARED["parts"][channel], _SHARED["model"], channel)
    return {"json": result["json"], "augmented_sim_config": result["augmented_sim_config"]}


def diagnose_parts(
    parts: dict[int, Recording], model: dict | None, channels: list[int], workers: int, pool_map
) -> list[dict]:
    """Every channel's diagnosis (JSON and augmented sim config), in channel order; ``pool_map(pool, func,
    jobs)`` runs them (bench.cli.analyse._pool_map: a refusal of any DUT is raised as its InputError)."""
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    import bench.diagnosis.diagnose  # noqa: F401  (lazy: imported before the workers fork, so they start warm)

    _SHARED.update(parts=parts, model=model)
    try:
        if workers <= 1 or len(channels) == 1:
            return [diagnose_shared(c) for c in channels]
        with ProcessPoolExecutor(max_workers=workers, mp_context=multiprocessing.get_context("fork")) as pool:
            return pool_map(pool, diagnose_shared, [(c,) for c in channels])
    finally:
        _SHARED.clear()
