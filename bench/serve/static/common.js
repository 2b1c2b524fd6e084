// Shared by the dashboard's pages: formatting, fetching, status colours. No run data goes through innerHTML.
"use strict";
const bench = {
  hms(s) {
    if (s === null || s === undefined || !isFinite(s)) return "–";
    s = Math.max(0, Math.round(s));
    const h = Math.floor(s / 3600), m = Math.floor((s % 3600) / 60), sec = s % 60;
    return `${h}:${String(m).padStart(2, "0")}:${String(sec).padStart(2, "0")}`;
  },
  clock(t) {  // POSIX seconds -> local date and time, short; with seconds when it is within the hour
    if (!t) return "–";
    const d = new Date(t * 1000), now = new Date();
    const near = Math.abs(d - now) < 3600e3;
    const time = d.toLocaleTimeString([], near ? {hour: "2-digit", minute: "2-digit", second: "2-digit"}
                                              : {hour: "2-digit", minute: "2-digit"});
    return d.toDateString() === now.toDateString() ? time : `${d.toLocaleDateString([], {month: "short", day: "numeric"})} ${time}`;
  },
  statusClass(status) {
    return {running: "st-running", completed: "st-ok", stopped: "st-warn", interrupted: "st-warn",
            aborted: "st-bad", failed: "st-bad", crashed: "st-bad", unsafe: "st-alarm",
            not_started: "st-warn", unreadable: "st-bad"}[status] || "st-warn";
  },
  el(tag, props = {}, ...children) {
    const e = document.createElement(tag);
    for (const [k, v] of Object.entries(props)) {
      if (k === "class") e.className = v; else if (k === "text") e.textContent = v; else e.setAttribute(k, v);
    }
    for (const c of children) e.append(c);
    return e;
  },
  setBar(bar, fraction, status) {
    const pct = Math.max(0, Math.min(100, 100 * fraction));
    bar.querySelector(".fill").className = "fill " + (status ? bench.statusClass(status) : "");
    bar.dataset.progress = pct.toFixed(1);
    bar.setAttribute("aria-valuenow", pct.toFixed(1));
    bar.querySelector(".fill").style.width = pct + "%";
    bar.querySelector(".pct").textContent = pct.toFixed(1) + " %";
  },
  bar(fraction, status) {
    const b = bench.el("div", {class: "bar small", role: "progressbar"}, bench.el("div", {class: "fill"}), bench.el("span", {class: "pct"}));
    bench.setBar(b, fraction, status);
    return b;
  },
  // poll(url, every, onData): fetch JSON now and then every `every` ms (slower while the server is away)
  poll(urlFn, every, onData) {
    const conn = document.getElementById("conn");
    const tick = async () => {
      let wait = every();
      try {
        const r = await fetch(urlFn(), {cache: "no-store", credentials: "same-origin"});
        if (!r.ok) throw new Error(`${r.status} ${r.statusText}`);
        onData(await r.json());
        conn.textContent = "updated " + new Date().toLocaleTimeString();
        conn.className = "conn ok";
      } catch (err) {
        conn.textContent = "server not answering (" + err.message + "); retrying";
        conn.className = "conn bad";
        wait = Math.max(wait, 5000);
      }
      setTimeout(tick, wait);
    };
    tick();
  },
};
