"""How a run store keeps a dwell's samples: the sample layouts and their chunked blobs (docs/run-store.md).

``SampleLayout`` is mixed into ``bench.data.store.RunStore``: it reads the store's ``meta`` and
``file``, and writes through its ``db`` inside the caller's transaction.
"""

from __future__ import annotations

import numpy as np

from bench.core.errors import InputError
from bench.data.storeschema import DwellRecord, SoakRecord

CHUNK = 65536
# How a dwell's samples are laid out (meta ``sample_layout``, docs/run-store.md):
# 1 (stores without the key): raw (n, 4) u16 rate1, temp1, rate2, temp2; status u8 (v1 frame flags).
# 2: raw (n, 2·k) u16, rate and temperature of each of the k channels in the dwell's channel_mask in
#    increasing channel order; status u32 (power mask | clip mask << 16).
SAMPLE_LAYOUT = 2
SAMPLE_LAYOUTS = (1, 2)  # the layouts this software reads


class SampleLayout:
    """A store's sample layout: the stored columns of a dwell's samples, and their chunks."""

    @property
    def sample_layout(self) -> int:
        """1 for stores written before N-channel fixtures, else ``SAMPLE_LAYOUT``."""
        if not hasattr(self, "_layout"):
            layout = self.meta("sample_layout", 1)
            if layout not in SAMPLE_LAYOUTS or isinstance(layout, bool):
                raise InputError(
                    str(self.file),
                    "meta.sample_layout",
                    layout,
                    f"one of {', '.join(map(str, SAMPLE_LAYOUTS))} "
                    "(the layouts this version reads; a newer one needs a newer gyrobench)",
                    "unknown run store sample layout",
                )
            self._layout = int(layout)
        return self._layout

    def _width(self, rec: DwellRecord | SoakRecord) -> int:
        """u16 columns of a stored sample frame of dwell ``rec``."""
        return 4 if self.sample_layout == 1 else 2 * len(mask_channels(rec.channel_mask))

    def _stored_columns(
        self, rec: DwellRecord | SoakRecord, raw: np.ndarray, status: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """The box's samples (raw: channel c at columns 2(c-1), 2(c-1)+1; status: power | clip << 16) as this
        store keeps them."""
        status = np.asarray(status, dtype=np.uint32)
        if self.sample_layout == 1:
            out = np.zeros((len(raw), 4), dtype=np.uint16)
            out[:, : min(4, raw.shape[1])] = raw[:, :4]
            return out, ((status & 0x3) | (((status >> 16) & 0x3) << 2)).astype(np.uint8)
        cols = [j for c in mask_channels(rec.channel_mask) for j in (2 * (c - 1), 2 * (c - 1) + 1)]
        return np.ascontiguousarray(raw[:, cols]), status

    def channel_counts(
        self, rec: DwellRecord | SoakRecord, raw: np.ndarray, channel: int
    ) -> tuple[np.ndarray, np.ndarray]:
        """(rate counts, temperature counts) of ``channel`` in a dwell's stored ``raw``, whatever the layout."""
        if self.sample_layout == 1:
            j = 2 * (channel - 1)
        else:
            chans = mask_channels(rec.channel_mask)
            if channel not in chans:
                raise KeyError(f"channel {channel} was not recorded in dwell {rec.step}")
            j = 2 * chans.index(channel)
        return raw[:, j], raw[:, j + 1]

    def _insert_chunks(self, table: str, row_id: int, seq: np.ndarray, raw: np.ndarray, status: np.ndarray) -> None:
        """The chunked blobs of one dwell or soak piece (inside the caller's transaction)."""
        seq32 = np.ascontiguousarray(seq, dtype="<u4")
        raw16 = np.ascontiguousarray(raw, dtype="<u2")
        st8 = np.ascontiguousarray(status, dtype="u1" if self.sample_layout == 1 else "<u4")
        for chunk, start in enumerate(range(0, max(len(seq32), 1), CHUNK)):
            end = start + CHUNK
            self.db.execute(
                f"INSERT INTO {table} VALUES (?,?,?,?,?,?)",
                (
                    row_id,
                    chunk,
                    len(seq32[start:end]),
                    seq32[start:end].tobytes(),
                    raw16[start:end].tobytes(),
                    st8[start:end].tobytes(),
                ),
            )

    def _chunks(self, rec: DwellRecord | SoakRecord | None, rows: list) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(seq, raw, status) from chunk rows (seq, raw, status, chunk, n), each checked against ``rec``."""
        width = 4 if rec is None else self._width(rec)
        st_type = "u1" if self.sample_layout == 1 else "<u4"
        if rec is not None:
            for r in rows:
                self._check_chunk(rec, r[3], r[4], *(len(b) if isinstance(b, bytes) else None for b in r[:3]))
        if not rows:
            return np.zeros(0, np.int64), np.zeros((0, width), np.uint16), np.zeros(0, np.dtype(st_type))
        seq = np.concatenate([np.frombuffer(r[0], "<u4") for r in rows]).astype(np.int64)
        raw = np.concatenate([np.frombuffer(r[1], "<u2") for r in rows]).reshape(-1, width)
        st = np.concatenate([np.frombuffer(r[2], st_type) for r in rows])
        return seq, raw, st


def mask_channels(mask: int) -> list[int]:
    """The channels (1-based, increasing) of a channel mask."""
    return [c for c in range(1, 33) if mask & (1 << (c - 1))]
