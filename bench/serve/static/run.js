// One run's live page: progress and ETA, temperature and rate plots (uPlot), faults, lost frames, events, reports.
"use strict";
(function () {
  const root = document.getElementById("run");
  const api = root.dataset.api;
  const every = Number(root.dataset.pollMs) || 2000;
  const $ = (id) => document.getElementById(id);
  const state = {since: null, eventsFrom: 0, events: [], t: [], sp: [], pv: [], dut: [], rate: [], summary: null};
  // x is bench time in seconds, ticked at round minutes or hours and labelled h:mm
  const X_INCRS = [60, 120, 300, 600, 900, 1800, 3600, 7200, 10800, 21600, 43200, 86400, 172800, 604800];
  const hm = (t) => `${Math.floor(t / 3600)}:${String(Math.floor((t % 3600) / 60)).padStart(2, "0")}`;
  const noPoints = {show: false};

  function plotWidth(el) { return Math.max(260, el.clientWidth); }
  function makePlot(el, series, yLabel, data) {
    return new uPlot({
      width: plotWidth(el), height: window.innerWidth < 600 ? 220 : 280,
      scales: {x: {time: false}},
      series: [{label: "bench time", value: (u, v) => v == null ? "–" : bench.hms(v)}, ...series],
      axes: [{label: "bench time (h:mm)", size: 40, incrs: X_INCRS, values: (u, splits) => splits.map(hm)},
             {label: yLabel, size: 56}],
      legend: {live: true},
      cursor: {drag: {x: true, y: false}},
    }, data, el);
  }
  const plots = {
    temp: makePlot($("plot-temp"), [
      {label: "setpoint", stroke: "#6b6b6b", width: 1.5, dash: [6, 4], points: noPoints, paths: uPlot.paths.stepped({align: 1}),
       value: (u, v) => v == null ? "–" : v.toFixed(1) + " °C"},
      {label: "chamber", stroke: "#c0392b", width: 2, points: noPoints, value: (u, v) => v == null ? "–" : v.toFixed(2) + " °C"},
      {label: "DUT", stroke: "#1f6fb5", width: 2, points: noPoints, value: (u, v) => v == null ? "–" : v.toFixed(2) + " °C"},
    ], "°C", [[], [], [], []]),
    rate: makePlot($("plot-rate"), [
      {label: "table rate", stroke: "#2e7d32", width: 2, points: noPoints, paths: uPlot.paths.stepped({align: 1}),
       value: (u, v) => v == null ? "–" : v.toFixed(2) + " °/s"},
    ], "°/s", [[], []]),
  };
  window.benchDashboard = {plots, state};
  window.addEventListener("resize", () => {
    for (const [key, p] of Object.entries(plots)) {
      const el = $(key === "temp" ? "plot-temp" : "plot-rate");
      p.setSize({width: plotWidth(el), height: window.innerWidth < 600 ? 220 : 280});
    }
  });

  function eventRow(e) {
    return bench.el("tr", {class: e.fault ? "ev-fault ev-" + e.kind : "ev-" + e.kind},
      bench.el("td", {class: "nowrap", text: bench.hms(e.t_bench)}),
      bench.el("td", {class: "nowrap", text: e.kind}),
      bench.el("td", {text: e.message}));
  }

  function show(s) {
    const status = $("status");
    status.textContent = s.status;
    status.className = "badge " + bench.statusClass(s.status);
    $("subtitle").textContent = `${s.procedure || "?"} · ${s.mode === "sim" ? "dry run" : "hardware"} · started ${bench.clock(s.started_wall)}`;
    const err = $("error");
    err.hidden = !s.error;
    err.textContent = s.error || "";
    bench.setBar($("progress"), s.progress, s.status);
    $("step").textContent = `${s.steps_done}/${s.steps_total}` + (s.current_step ? `: ${s.current_step}` : "");
    $("dwells").textContent = `${s.dwells_done}/${s.dwells_total}`;
    if (s.status === "running") {
      $("eta-label").textContent = "ends";
      $("eta").textContent = s.finish_wall ? `≈ ${bench.clock(s.finish_wall)} (in ${bench.hms(s.eta_wall_s)})`
                                           : (s.eta_bench_s != null ? `${bench.hms(s.eta_bench_s)} of bench time left` : "–");
    } else {
      $("eta-label").textContent = "ended";
      $("eta").textContent = bench.clock(s.ended_wall);
    }
    $("bench-time").textContent = bench.hms(s.t_bench_s) + (s.speed && s.speed > 1.5 && s.status === "running" ? ` (×${s.speed.toFixed(0)})` : "");
    $("faults").textContent = String(s.faults);
    $("lost").textContent = String(s.lost_frames);
    $("trips").textContent = String(s.interlock_trips);
    $("redone").textContent = String(s.steps_redone);
    const ended = $("ended-by");
    ended.hidden = !s.ended_by;
    ended.textContent = s.ended_by ? "ended by " + s.ended_by : "";
    const note = $("note");
    const noteText = s.note && !(s.ended_by || "").endsWith(s.note) ? s.note : "";  // not the ending event again
    note.hidden = !noteText;
    if (noteText.length > 240) {  // a long status message: its start, and the rest on request
      const details = bench.el("details", {}, bench.el("summary", {text: noteText.slice(0, 200) + "…"}),
                               bench.el("p", {text: noteText}));
      if (note.firstChild && note.firstChild.open) details.open = true;
      note.replaceChildren(details);
    } else {
      note.textContent = noteText;
    }
    $("alarm").hidden = s.status !== "unsafe";
    document.title = `${Math.round(100 * s.progress)} % ${root.dataset.name} · gyrobench`;
  }

  function update(d) {
    state.summary = d.summary;
    show(d.summary);
    const m = d.monitor;
    if (m.t.length) {
      for (let i = 0; i < m.t.length; i++) {
        state.t.push(m.t[i]); state.sp.push(m.sp[i]); state.pv.push(m.pv[i]);
        state.dut.push(m.dut[i]); state.rate.push(m.rate[i]);
      }
      state.since = m.t[m.t.length - 1];
      plots.temp.setData([state.t, state.sp, state.pv, state.dut]);
      plots.rate.setData([state.t, state.rate]);
    }
    if (d.events.length) {
      state.events.push(...d.events);
      if (state.events.length > 4000) state.events = state.events.slice(-2000);  // the page shows the latest only
      state.eventsFrom = d.events_total;
      const recent = state.events.slice(-200).reverse();
      $("events-body").replaceChildren(...recent.map(eventRow));
      const faults = state.events.filter((e) => e.fault).slice(-100).reverse();
      $("faults-body").replaceChildren(...(faults.length ? faults.map(eventRow)
        : [bench.el("tr", {}, bench.el("td", {colspan: "3", class: "muted", text: "none"}))]));
    }
    $("lost-body").replaceChildren(...(d.lost_frames.length ? d.lost_frames.map((l) => bench.el("tr", {},
      bench.el("td", {text: String(l.step)}), bench.el("td", {text: `${l.rate_dps} °/s at ${l.temperature_c} °C`}),
      bench.el("td", {class: "num", text: String(l.lost_frames)}), bench.el("td", {class: "num", text: String(l.samples)})))
      : [bench.el("tr", {}, bench.el("td", {colspan: "4", class: "muted", text: "none"}))]));
    $("reports").replaceChildren(...(d.reports.length ? reportItems(d.reports)
      : [bench.el("li", {class: "muted", text: "none found" + (d.summary.status === "running" ? " (the run is still going)" : "")})]));
  }

  // a lot run: its summary first, then one line per DUT folder (its files side by side), folded away
  function reportItems(reports) {
    const lot = reports.filter((r) => r.kind === "lot");
    const folders = new Map();
    for (const r of reports.filter((r) => r.kind !== "lot")) {
      if (!folders.has(r.folder)) folders.set(r.folder, []);
      folders.get(r.folder).push(r);
    }
    const line = (folder, rs) => bench.el("li", {}, bench.el("span", {text: folder + ": "}),
      ...rs.flatMap((r, i) => [i ? " · " : "", bench.el("a", {href: r.href, text: r.title.slice(folder.length + 1)})]));
    const items = lot.map((r) => bench.el("li", {class: "lot"}, bench.el("a", {href: r.href, text: r.title})));
    const lines = [...folders].map(([f, rs]) => line(f, rs));
    if (!lot.length || lines.length < 2) return [...items, ...lines];
    return [...items, bench.el("li", {}, bench.el("details", {}, bench.el("summary", {text: `${lines.length} DUT reports`}),
      bench.el("ul", {class: "links"}, ...lines)))];
  }

  const url = () => api + "?" + new URLSearchParams(state.since === null ? {events_from: state.eventsFrom}
                                                                         : {since: state.since, events_from: state.eventsFrom});
  // a finished run is still looked at now and then: `bench resume` may continue it
  bench.poll(url, () => (state.summary && state.summary.status !== "running" ? 5 * every : every), update);
})();
