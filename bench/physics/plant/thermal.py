"""The plant's thermal network: air → package → die (the sensor) → sense element, integrated exactly.

The chamber's thermal grid steps it (``ThermalNetwork.step``); the DAQ reads its temperatures and
the hysteresis state, interpolated, at its sample times (``ThermalNetwork.at``).
"""

from __future__ import annotations

import math
import threading

import numpy as np
from scipy.signal import lfilter

# ---------------------------------------------------------------------------------------------
# Thermal network: package, die (sensor), sense element, integrated exactly (ZOH) in modal form
# ---------------------------------------------------------------------------------------------


class ThermalNetwork:
    """Three nodes, air → package → die → sense; self-heating into the die while powered.

    Linear, so it is integrated exactly on the grid: the zero-order-hold discretisation is
    diagonalised and each mode is a first-order recursion run by ``lfilter`` over a chunk.
    """

    def __init__(
        self,
        net: dict[str, float],
        sense: dict[str, float] | None,
        start_c: float,
        start_t: float,
        dt: float,
        hysteresis: dict[str, float] | None = None,
    ):
        tp, td, rd = net["package_tau_s"], net["die_tau_s"], net["die_capacity_ratio"]
        cp, cd = 1.0, rd
        r_ap, r_pd = tp / cp, td / cd
        if sense is not None:
            cs = cd * sense["capacity_ratio"]
            r_ds = sense["tau_s"] / cs
        else:  # the sense element tied to the die: a tiny, fast node that follows it exactly
            cs, r_ds = cd * 1e-3, None
        g = np.zeros((3, 3))
        g[0, 0] = -(1 / r_ap + 1 / r_pd)
        g[0, 1] = 1 / r_pd
        g[1, 0] = 1 / r_pd
        g[1, 1] = -1 / r_pd
        if r_ds is not None:
            g[1, 1] -= 1 / r_ds
            g[1, 2] = 1 / r_ds
            g[2, 1] = 1 / r_ds
            g[2, 2] = -1 / r_ds
        c = np.array([cp, cd, cs])
        b = np.zeros((3, 2))
        b[0, 0] = 1 / r_ap
        b[1, 1] = 1.0  # power in °C·C_p/s
        self.tied = r_ds is None
        a = g / c[:, None]
        bm = b / c[:, None]
        if self.tied:  # integrate package + die only; sense := die
            a, bm = a[:2, :2], bm[:2]
        self.power = net["self_heating_c"] / (r_ap + r_pd)
        lam, v = np.linalg.eig(a)
        lam, v = lam.real, v.real
        vinv = np.linalg.inv(v)
        phi_diag = np.exp(lam * dt)
        # ZOH input matrix in modal coordinates: (e^{λdt} − 1)/λ · V⁻¹B
        gam = ((phi_diag - 1.0) / lam)[:, None] * (vinv @ bm)
        self.a_modal, self.g_modal, self.v, self.vinv = phi_diag, gam, v, vinv
        n = a.shape[0]
        self.x = np.full(n, float(start_c))
        self.t = float(start_t)
        self.power_events: list[tuple[float, bool]] = [(-math.inf, False)]
        self.hyst = hysteresis
        if hysteresis is not None:
            w = hysteresis["width_c"]
            self.widths = (0.5 * w, w, 2.0 * w)
            self.play = [float(start_c)] * 3
        self._lock = threading.Lock()  # the chamber's server thread steps it, the DAQ's clock thread reads it
        cap = 4096
        self._t = np.full(cap, np.nan)
        self._hist = np.zeros((cap, 4))  # package, die, sense, hysteresis state (−1…1)
        self._n = 0
        self._append(np.array([self.t]), self.x[None, :], np.array([0.0]))

    def _append(self, t: np.ndarray, x: np.ndarray, h: np.ndarray) -> None:
        rows = np.column_stack([x[:, 0], x[:, 1], x[:, 1] if self.tied else x[:, 2], h])
        need = self._n + len(t)
        if need > len(self._t):
            keep = min(self._n, 16384)  # samples are asked for soon after the grid reaches them (4.5 h kept)
            self._t[:keep] = self._t[self._n - keep : self._n]
            self._hist[:keep] = self._hist[self._n - keep : self._n]
            self._n = keep
            need = keep + len(t)
            if need > len(self._t):
                size = max(2 * need, 4096)
                t_new, h_new = np.full(size, np.nan), np.zeros((size, 4))
                t_new[:keep], h_new[:keep] = self._t[:keep], self._hist[:keep]
                self._t, self._hist = t_new, h_new
        self._t[self._n : need] = t
        self._hist[self._n : need] = rows
        self._n = need

    def set_power(self, t: float, on: bool) -> None:
        self.power_events.append((float(t), bool(on)))

    def _powered_at(self, times: np.ndarray) -> np.ndarray:
        ev_t = np.array([e[0] for e in self.power_events])
        ev_on = np.array([e[1] for e in self.power_events], dtype=float)
        return ev_on[np.searchsorted(ev_t, times, side="right") - 1]

    def step(self, grid_t: np.ndarray, air_c: np.ndarray) -> None:
        """Integrate over the chamber's new grid points (times ``grid_t``, air after each step)."""
        if len(grid_t) == 0:
            return
        with self._lock:
            self._step(grid_t, air_c)

    def _step(self, grid_t: np.ndarray, air_c: np.ndarray) -> None:
        prev_t = np.concatenate([[self.t], grid_t[:-1]])
        u = np.vstack([air_c, self.power * self._powered_at(prev_t)])
        drive = self.g_modal @ u
        z0 = self.vinv @ self.x
        z = np.empty_like(drive)
        for i, a in enumerate(self.a_modal):
            z[i], _ = lfilter([1.0], [1.0, -a], drive[i], zi=[a * z0[i]])
        x = (self.v @ z).T
        self.x = x[-1].copy()
        self.t = float(grid_t[-1])
        h = np.zeros(len(grid_t))
        if self.hyst is not None:
            sense = x[:, 1] if self.tied else x[:, 2]
            h = self._play(sense)
        self._append(grid_t, x, h)

    def _play(self, temp: np.ndarray) -> np.ndarray:
        """Sum of play (backlash) operators: (T − s_j)/w_j averaged, in −1…1."""
        out = np.zeros(len(temp))
        for j, w in enumerate(self.widths):
            s = self.play[j]
            col = np.empty(len(temp))
            for i, tc in enumerate(temp.tolist()):
                if tc - s > w:
                    s = tc - w
                elif s - tc > w:
                    s = tc + w
                col[i] = s
            self.play[j] = s
            out += (temp - col) / w
        return out / len(self.widths)

    def at(self, times: np.ndarray) -> np.ndarray:
        """(n, 4): package, die, sense temperature (°C) and hysteresis state at ``times``."""
        with self._lock:
            t = self._t[: self._n]
            return np.column_stack([np.interp(times, t, self._hist[: self._n, j]) for j in range(4)])
