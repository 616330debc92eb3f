"""The operator view's page (HTML + JS); plotly.min.js comes from the installed plotly package,
the data from the dashboard's websocket (see :mod:`gridmpc.runtime.dashboard`)."""

PAGE = r"""<!DOCTYPE html>
<html><head><meta charset="utf-8"><title>__TITLE__</title>
<script src="/plotly.min.js"></script>
<style>
body{font-family:sans-serif;margin:0;background:#f4f4f4;color:#222}
header{background:#263238;color:#fff;padding:8px 14px;display:flex;gap:24px;align-items:center;flex-wrap:wrap}
header h1{font-size:17px;margin:0;font-weight:600}
.big{font-size:20px;font-variant-numeric:tabular-nums}
#alarm{padding:6px 12px;border-radius:4px;font-weight:600}
.alarm-on{background:#c62828;color:#fff}.alarm-off{background:#2e7d32;color:#fff}
main{display:grid;grid-template-columns:minmax(0,3fr) minmax(340px,2fr);gap:10px;padding:10px}
.card{background:#fff;border-radius:6px;padding:8px 10px;box-shadow:0 1px 2px #0002}
.card h2{font-size:14px;margin:2px 0 6px;color:#37474f}
.chart{height:230px}
table{border-collapse:collapse;width:100%;font-size:13px;font-variant-numeric:tabular-nums}
td,th{border-bottom:1px solid #ddd;padding:3px 6px;text-align:left}th{color:#555;font-weight:600}
.st-ok{color:#2e7d32;font-weight:600}.st-predicting{color:#ef6c00;font-weight:600}
.st-fallback{color:#c62828;font-weight:600}.st-silent{color:#fff;background:#616161;font-weight:600}.st-stopped{color:#777}
.st-lost{color:#fff;background:#b71c1c;font-weight:700}.why{font-size:11px;color:#777}
#lost{padding:6px 12px;border-radius:4px;font-weight:600;background:#b71c1c;color:#fff}
.low{color:#c62828;font-weight:700}.invalid{color:#999}
#events{max-height:200px;overflow:auto;font-size:12px}
#conn{font-size:12px;color:#cfd8dc}
</style></head><body>
<header><h1>__TITLE__</h1>
<div>t = <span id="t-plant" class="big">–</span> s</div>
<div id="run-state">waiting for data</div>
<div id="alarm" class="alarm-off">no mode below threshold</div>
<div id="lost" style="display:none"></div>
<div id="conn">connecting</div></header>
<main>
<div>
 <div class="card"><h2>Tie-line flows [pu]</h2><div id="chart-ties" class="chart"></div></div>
 <div class="card"><h2>Angle differences between areas (centre of inertia) [deg]</h2><div id="chart-angles" class="chart"></div></div>
 <div class="card"><h2>Speeds: each area's centre of inertia [pu] and the spread of all machines [1e-3 pu]</h2><div id="chart-speeds" class="chart"></div></div>
 <div class="card"><h2>Least-damped valid inter-area mode (mode meter, 10 s window) [%]</h2><div id="chart-modes" class="chart"></div></div>
</div>
<div>
 <div class="card"><h2>Latest values</h2><table id="latest"><thead><tr><th>signal</th><th>value</th><th>at t [s]</th></tr></thead><tbody></tbody></table></div>
 <div class="card"><h2>Inter-area modes (0.1-1 Hz), threshold <span id="threshold"></span> %</h2>
  <table id="modes"><thead><tr><th>f [Hz]</th><th>damping [%]</th><th>largest on</th><th>validity</th></tr></thead><tbody></tbody></table>
  <div id="mode-note" style="font-size:11px;color:#777"></div>
  <h2 style="margin-top:10px">Ambient estimate (correlations, last 300 s)</h2>
  <table id="ambient"><thead><tr><th>f [Hz]</th><th>damping [%]</th><th>largest on</th><th>validity</th></tr></thead><tbody></tbody></table>
  <div id="ambient-note" style="font-size:11px;color:#777"></div></div>
 <div class="card"><h2>Mode shape over the bus frequencies (least-damped valid mode) [mHz, deg]</h2>
  <div id="chart-shape" style="height:260px"></div><div id="shape-note" style="font-size:11px;color:#777"></div></div>
 <div class="card"><h2>Controllers</h2><table id="controllers"><thead><tr><th>area</th><th>state</th><th>mode</th><th>QP [ms]</th><th>data age [s]</th><th>estimator</th></tr></thead><tbody></tbody></table></div>
 <div class="card"><h2>Faults and events</h2><div id="chart-timeline" style="height:150px"></div><div id="events"></div></div>
</div>
</main>
<script>
const RATE = __RATE__;
const colours = ["#1f77b4","#d62728","#2ca02c","#9467bd","#ff7f0e","#8c564b","#17becf","#bcbd22"];
const layout = (ytitle) => ({margin:{l:55,r:10,t:8,b:30}, xaxis:{title:"t [s]"}, yaxis:{title:ytitle},
  legend:{orientation:"h", y:1.12, font:{size:11}}, uirevision:"keep"});
const cfg = {displayModeBar:false, responsive:true};
let inited = false;
function esc(s){return String(s).replace(/[&<>"]/g, c => ({"&":"&amp;","<":"&lt;",">":"&gt;",'"':"&quot;"}[c]));}
function fmt(v, d){return (v === null || v === undefined) ? "–" : Number(v).toFixed(d);}
function update(s){
  document.getElementById("t-plant").textContent = s.t.toFixed(2);
  document.getElementById("run-state").textContent = s.stopped ? "run finished" : "running";
  const lost = s.controllers.filter(c => c.state === "lost").map(c => c.name);
  const lb0 = document.getElementById("lost");
  lb0.style.display = lost.length ? "" : "none";
  lb0.textContent = lost.length ? "LOST: " + lost.join(", ") : "";
  document.getElementById("threshold").textContent = (100*s.threshold).toFixed(0);
  const al = document.getElementById("alarm");
  const low = s.modes.filter(m => m.alarm);
  al.className = low.length ? "alarm-on" : "alarm-off";
  al.textContent = low.length ? "ALARM: " + low.map(m => m.freq_hz.toFixed(2)+" Hz at "+(100*m.damping).toFixed(1)+" %").join(", ")
                              : "no valid mode below " + (100*s.threshold).toFixed(0) + " %";
  const T = s.strip.t, sig = s.strip.signals;
  const ties = Object.keys(sig).filter(k => k.startsWith("P_"));
  const angs = Object.keys(sig).filter(k => k.startsWith("dtheta_"));
  Plotly.react("chart-ties", ties.map((k,i) => ({x:T, y:sig[k], name:k.replace("P_","P ").replace("_","-"), line:{color:colours[i], width:1.5}})), layout("P [pu]"), cfg);
  Plotly.react("chart-angles", angs.map((k,i) => ({x:T, y:sig[k].map(v => v*180/Math.PI), name:k.replace("dtheta_","").replace("_"," - "), line:{color:colours[i+3], width:1.5}})), layout("angle [deg]"), cfg);
  const sp = s.strip.speeds;
  const tr = Object.keys(sp).map((k,i) => ({x:T, y:sp[k], name:k.replace("omega_coi_","")+" centre of inertia", line:{color:colours[i], width:1.8}}));
  tr.push({x:T, y:s.strip.spread.map(v => 1e3*v), name:"spread (max - min), 1e-3 pu", yaxis:"y2", line:{color:"#777", width:1, dash:"dot"}});
  const ls = layout("speed [pu]"); ls.yaxis2 = {overlaying:"y", side:"right", title:"spread [1e-3 pu]", showgrid:false}; ls.margin.r = 55;
  Plotly.react("chart-speeds", tr, ls, cfg);
  const mh = s.mode_history;
  const lm = layout("damping [%]");
  if (T.length) lm.xaxis.range = [T[0], T[T.length - 1]];      // the strip charts' time span
  lm.shapes = [{type:"line", xref:"paper", x0:0, x1:1, y0:100*s.threshold, y1:100*s.threshold, line:{color:"#c62828", dash:"dash"}}];
  Plotly.react("chart-modes", [{x:mh.map(h => h[0]), y:mh.map(h => 100*h[2]), text:mh.map(h => h[1].toFixed(2)+" Hz"),
     mode:"lines+markers", name:"least-damped valid mode", line:{color:"#37474f"}}], lm, cfg);
  // latest values
  const lt = s.latest, lb = document.querySelector("#latest tbody");
  lb.innerHTML = Object.keys(sig).map(k => `<tr><td>${esc(k)}</td><td id="val-${esc(k)}" data-t="${lt.t}" data-value="${lt[k]}">` +
     (k.startsWith("dtheta_") ? fmt(lt[k]*180/Math.PI, 3) + " deg" : fmt(lt[k], 5) + " pu") + `</td><td>${fmt(lt.t, 3)}</td></tr>`).join("");
  // modes
  document.querySelector("#modes tbody").innerHTML = s.modes.map(m =>
    `<tr class="${m.valid ? (m.alarm ? "low" : "") : "invalid"}"><td>${m.freq_hz.toFixed(3)}</td><td>${(100*m.damping).toFixed(1)}</td>` +
    `<td>${esc(m.signal)}</td><td>${m.validity.toFixed(2)}${m.valid ? "" : " (not valid)"}</td></tr>`).join("") ||
    `<tr><td colspan="4">no mode in the band</td></tr>`;
  document.getElementById("mode-note").textContent = "window " + s.mode_note;
  const modeRows = (ms, none) => ms.map(m =>
    `<tr class="${m.valid ? (m.alarm ? "low" : "") : "invalid"}"><td>${m.freq_hz.toFixed(3)}</td><td>${(100*m.damping).toFixed(1)}</td>` +
    `<td>${esc(m.signal)}</td><td>${m.validity.toFixed(2)}${m.valid ? "" : " (not valid)"}</td></tr>`).join("") ||
    `<tr><td colspan="4">${none}</td></tr>`;
  document.querySelector("#ambient tbody").innerHTML = modeRows(s.ambient_modes, "no estimate yet");
  document.getElementById("ambient-note").textContent = s.ambient_note;
  const sh = s.mode_shape;
  if (sh && sh.buses) {
    const areas = [...new Set(sh.areas)];
    Plotly.react("chart-shape", areas.map((a,i) => { const ix = sh.areas.map((x,j) => x === a ? j : -1).filter(j => j >= 0);
      return {type:"scatterpolar", mode:"markers", name:a, r:ix.map(j => sh.amplitude_mhz[j]), theta:ix.map(j => sh.phase_deg[j]),
              text:ix.map(j => "bus " + sh.buses[j]), hoverinfo:"text+r+theta", marker:{color:colours[i % colours.length], size:8}}; }),
      {margin:{l:30,r:30,t:20,b:20}, legend:{orientation:"h"}, uirevision:"keep", polar:{radialaxis:{title:"mHz"}}}, cfg);
    document.getElementById("shape-note").textContent = sh.freq_hz.toFixed(3) + " Hz at " + (100*sh.damping).toFixed(1) +
      " %: buses in phase swing together, opposite ones against each other";
  } else {
    Plotly.react("chart-shape", [{type:"scatterpolar", r:[], theta:[]}], {showlegend:false, margin:{l:30,r:30,t:20,b:20}, uirevision:"keep", polar:{radialaxis:{title:"mHz"}}}, cfg);
    document.getElementById("shape-note").textContent = "no valid mode with bus frequencies";
  }
  // controllers
  document.querySelector("#controllers tbody").innerHTML = s.controllers.map(c => {
    const est = c.estimator ? Object.entries(c.estimator).map(([k,v]) => esc(k.replace("est_",""))+" "+esc(v)).join(", ") : "n/a";
    return `<tr><td>${esc(c.name)}</td><td><span id="ctrl-${esc(c.name)}-state" class="st-${c.state}">${c.state}</span>` +
      (c.why ? `<div id="ctrl-${esc(c.name)}-why" class="why">${esc(c.why)}</div>` : "") + `</td>` +
      `<td id="ctrl-${esc(c.name)}-mode" data-t="${c.t_cmd}">${esc(c.mode ?? "–")}</td><td>${fmt(c.qp_ms, 2)}</td>` +
      `<td>${fmt(c.data_age_s, 2)}</td><td style="font-size:11px">${est}</td></tr>`; }).join("");
  // timeline
  const tl = s.timeline.filter(e => e.t !== null);
  const kinds = {event:["plant event","#616161",0], fault:["injected fault","#c62828",1], note:["process note","#1565c0",2]};
  const traces = Object.entries(kinds).map(([k,[name,col,y]]) => {const ev = tl.filter(e => e.kind === k);
    return {x:ev.map(e => e.t), y:ev.map(() => y), text:ev.map(e => e.what), mode:"markers", name:name,
            marker:{color:col, size:10, symbol:k === "fault" ? "diamond" : "circle"}, hoverinfo:"x+text"};});
  const tlay = {margin:{l:90,r:10,t:4,b:28}, showlegend:false, uirevision:"keep",
    xaxis:{title:"t [s]", range:[0, Math.max(s.t, 1)]}, yaxis:{tickvals:[0,1,2], ticktext:["plant events","faults","notes"], range:[-0.5,2.5]},
    shapes:[{type:"line", x0:s.t, x1:s.t, yref:"paper", y0:0, y1:1, line:{color:"#999", dash:"dot"}}]};
  Plotly.react("chart-timeline", traces, tlay, cfg);
  document.getElementById("events").innerHTML = s.timeline.slice().reverse().map(e =>
    `<div><b>${e.t === null ? "?" : e.t.toFixed(2)}</b> ${esc(e.kind)}: ${esc(e.what)}${e.accepted === false ? " (refused)" : ""}</div>`).join("");
}
let latest = null, pending = false;
function draw(){
  pending = false;
  const d = latest; latest = null;
  if (d === null) return;
  try { update(JSON.parse(d)); } catch (e) { document.getElementById("conn").textContent = "display error: " + e; }
}
function connect(){
  const ws = new WebSocket((location.protocol === "https:" ? "wss://" : "ws://") + location.host + "/ws");
  ws.onopen = () => { document.getElementById("conn").textContent = "live, " + RATE + " updates/s"; };
  // draw the newest snapshot only: on a busy machine a redraw can take longer than the update
  // period, and drawing every one would queue them up (the page falls behind, the browser stalls)
  ws.onmessage = (ev) => { latest = ev.data; if (!pending) { pending = true; setTimeout(draw, 0); } };
  ws.onclose = () => { document.getElementById("conn").textContent = "disconnected, retrying"; setTimeout(connect, 1000); };
}
connect();
</script></body></html>
"""
