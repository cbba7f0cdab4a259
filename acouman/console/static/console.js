// acouman console: live view of the loop's snapshots and the operator's commands, over one websocket.
"use strict";
(function () {
  const $ = (id) => document.getElementById(id);
  const view = $("view"), ctx = view.getContext("2d");
  const S = {
    ws: null, client: null, status: {}, state: null, paths: [], goals: [], slice: null, image: null,
    imgW: 480, imgH: 480, H: null, Hinv: null, corr: 1, errors: [], computes: [], states: 0, rateT: performance.now(),
    rate: 0, lastFail: null, boardBad: [], replay: null, replayFrame: null, dragging: false, lastDrag: 0, cal: null, lastOk: {}, received: [],
  };

  // ---- geometry: world (m) <-> image pixel <-> canvas pixel, through the camera's homography
  function inv3(m) {
    const [a, b, c] = m[0], [d, e, f] = m[1], [g, h, i] = m[2];
    const A = e * i - f * h, B = -(d * i - f * g), C = d * h - e * g;
    const det = a * A + b * B + c * C;
    return [[A / det, -(b * i - c * h) / det, (b * f - c * e) / det],
            [B / det, (a * i - c * g) / det, -(a * f - c * d) / det],
            [C / det, -(a * h - b * g) / det, (a * e - b * d) / det]];
  }
  function apply(m, x, y) {
    const w = m[2][0] * x + m[2][1] * y + m[2][2];
    return [(m[0][0] * x + m[0][1] * y + m[0][2]) / w, (m[1][0] * x + m[1][1] * y + m[1][2]) / w];
  }
  function toCanvas(x, y) {
    const [u, v] = apply(S.Hinv, x / S.corr, y / S.corr);
    return [u * view.width / S.imgW, v * view.height / S.imgH];
  }
  function toWorld(cx, cy) {
    const [x, y] = apply(S.H, cx * S.imgW / view.width, cy * S.imgH / view.height);
    return [x * S.corr, y * S.corr];
  }
  function setCamera(cam) {
    if (!cam) return;
    S.H = cam.H; S.Hinv = inv3(cam.H); S.corr = cam.correction; S.imgW = cam.width; S.imgH = cam.height;
  }

  // ---- messages
  function say(text, refused) {
    const m = $("message");
    m.textContent = text;
    m.className = refused ? "refused" : "";
  }
  function send(obj) {
    if (S.ws && S.ws.readyState === 1) S.ws.send(JSON.stringify(obj));
  }

  function connect() {
    const ws = new WebSocket((location.protocol === "https:" ? "wss://" : "ws://") + location.host + "/ws");
    ws.binaryType = "blob";
    S.ws = ws;
    ws.onopen = () => { $("conn").textContent = "connected"; $("conn").className = "pill ok"; };
    ws.onclose = () => {
      $("conn").textContent = "disconnected"; $("conn").className = "pill bad";
      setTimeout(connect, 1000);
    };
    ws.onmessage = (ev) => {
      if (typeof ev.data !== "string") { showImage(ev.data); return; }
      const m = JSON.parse(ev.data);
      if (m.type === "hello") { S.client = m.client; onStatus(m); }
      else if (m.type === "status") onStatus(m);
      else if (m.type === "state") onState(m);
      else if (m.type === "paths") { S.paths = m.paths || []; S.goals = m.goals || []; S.dirty = true; }
      else if (m.type === "slice") { S.slice = m; drawSlice(); }
      else if (m.type === "refused") say("Refused: " + m.message, true);
      else if (m.type === "ok") onOk(m);
    };
  }

  function showImage(blob) {
    if (S.replay) return;
    const url = URL.createObjectURL(blob);
    const img = new Image();
    img.onload = () => { if (S.image) URL.revokeObjectURL(S.image.src); S.image = img; S.dirty = true; };
    img.src = url;
  }

  function onOk(m) {
    S.lastOk[m.command] = m;
    if (m.command === "calibrate") showCalibration(m.calibration);
    else if (m.command === "calibration_save") say("calibration saved to " + m.saved);
    else if (m.command === "replay_open") openReplay(m.replay);
    else if (m.command === "replay_seek") { S.replayFrame = m.frame; S.dirty = true; $("replay-info").textContent = `t = ${m.frame.t.toFixed(2)} s`; }
    else if (m.command !== "target") say(m.command + ": done");
  }

  function onStatus(m) {
    S.status = m;
    setCamera(m.camera);
    const mine = m.holder && m.holder === S.client;
    $("lockinfo").textContent = mine ? "you have control" : (m.holder ? "observer (someone else steers)" : "observer");
    $("lockinfo").className = "pill" + (mine ? " you" : "");
    $("take").hidden = mine; $("release").hidden = !mine;
    $("token").hidden = !m.token_required || mine;
    $("runinfo").textContent = m.running ? `${m.task} run` + (m.estopped ? " - STOPPED" : "") : "no run";
    $("runinfo").className = "pill" + (m.estopped ? " bad" : m.running ? " ok" : "");
    $("estop-clear").hidden = !m.estopped;
    const n = m.n || 1, sel = $("object");
    if (sel.options.length !== n) {
      sel.innerHTML = "";
      for (let i = 0; i < n; i++) sel.add(new Option(String(i + 1), String(i)));
    }
    fill($("formation"), m.formations);
    fill($("logs"), m.logs);
    const notes = $("notes"); notes.innerHTML = "";
    for (const t of (m.notes || []).concat(m.loop_messages || [])) { const li = document.createElement("li"); li.textContent = t; notes.appendChild(li); }
  }
  function fill(sel, items) {
    items = items || [];
    const now = Array.from(sel.options).map((o) => o.value).join("|");
    if (now === items.join("|")) return;
    const keep = sel.value; sel.innerHTML = "";
    for (const v of items) sel.add(new Option(v.split("/").slice(-2).join("/"), v));
    if (items.includes(keep)) sel.value = keep;
  }

  function onState(m) {
    S.state = m; S.states++; S.dirty = true;
    S.received.push(m.k); if (S.received.length > 500) S.received.shift();
    const now = performance.now();
    if (now - S.rateT > 1000) { S.rate = S.states * 1000 / (now - S.rateT); S.states = 0; S.rateT = now; }
    let e = 0, c = 0;
    const src = m.truth || m.estimate;
    for (let i = 0; i < (m.reference || []).length; i++) {
      const r = m.reference[i], p = src && src[i];
      if (r && p && r[0] !== null && p[0] !== null) { e += Math.hypot(r[0] - p[0], r[1] - p[1]); c++; }
    }
    push(S.errors, c ? 1e3 * e / c : null); push(S.computes, m.compute_ms);
    // boards: red while the board's count of failed periods rose in the last second
    if (S.lastFail && m.boards.length === S.lastFail.length)
      m.boards.forEach((f, i) => { if (f > S.lastFail[i]) S.boardBad[i] = now; });
    S.lastFail = m.boards.slice();
    // the text round the view changes the page's layout: only when it changed, and at most 5 times a second
    if (now - (S.texted || 0) < 200 && !m.estopped) return;
    S.texted = now;
    const html = m.boards.length ? m.boards.map((f, i) => {
      const bad = S.boardBad[i] && now - S.boardBad[i] < 1000;
      return `<span class="${bad ? "bad" : ""}">board ${i}: ${bad ? "NO ACK" : "ack"} (${f} failed)</span>`;
    }).join("") : "no generator boards on this path";
    setText("boards", html, true);
    setText("outputs", `${m.duties_on} outputs on` + (m.estopped ? " (emergency stop)" : "") +
      `, mode ${m.mode || "(the task's)"}, ${m.overruns} overrun(s), last period ${m.acked ? "acknowledged" : "NOT acknowledged"}`);
    setText("clock", `t = ${m.t.toFixed(2)} s`);
    setText("rate", `${S.rate.toFixed(1)} updates/s`);
  }
  const shown = {};
  function setText(id, text, html) {
    if (shown[id] === text) return;
    shown[id] = text;
    if (html) $(id).innerHTML = text; else $(id).textContent = text;
  }
  function push(a, v) { a.push(v); if (a.length > 250) a.shift(); }

  // ---- drawing
  function dot(x, y, r, color, fill) {
    if (x === null || y === null) return;
    const [cx, cy] = toCanvas(x, y);
    ctx.beginPath(); ctx.arc(cx, cy, r, 0, 2 * Math.PI);
    if (fill) { ctx.fillStyle = color; ctx.fill(); } else { ctx.strokeStyle = color; ctx.lineWidth = 2; ctx.stroke(); }
  }
  function heading(p, color) {
    if (!p || p.length < 3 || p[2] === null || p[0] === null) return;
    const [a, b] = toCanvas(p[0], p[1]), [c, d] = toCanvas(p[0] + 0.008 * Math.cos(p[2]), p[1] + 0.008 * Math.sin(p[2]));
    ctx.beginPath(); ctx.moveTo(a, b); ctx.lineTo(c, d); ctx.strokeStyle = color; ctx.lineWidth = 2; ctx.stroke();
  }
  // drawn once per animation frame, and only when something new came (a light page for the Pi's network)
  function draw() {
    requestAnimationFrame(draw);
    if (!S.H || !S.dirty) return;
    S.dirty = false;
    ctx.fillStyle = "#111"; ctx.fillRect(0, 0, view.width, view.height);
    if (S.image && !S.replay) ctx.drawImage(S.image, 0, 0, view.width, view.height);
    // the manipulation area
    const h = S.status.pool_half_width || 0.05;
    ctx.strokeStyle = "#556"; ctx.lineWidth = 1; ctx.beginPath();
    [[-h, -h], [h, -h], [h, h], [-h, h], [-h, -h]].forEach(([x, y], i) => { const [u, v] = toCanvas(x, y); i ? ctx.lineTo(u, v) : ctx.moveTo(u, v); });
    ctx.stroke();
    ctx.strokeStyle = "rgba(90,220,90,0.45)";
    for (const path of S.replay ? [] : S.paths) {
      ctx.beginPath();
      path.forEach(([x, y], i) => { const [u, v] = toCanvas(x, y); i ? ctx.lineTo(u, v) : ctx.moveTo(u, v); });
      ctx.stroke();
    }
    for (const g of S.goals) if (g) dot(g[0], g[1], 4, "#6f6", false);
    const m = S.replay ? S.replayFrame : S.state;
    if (!m) return;
    const rows = (a) => a || [];
    rows(m.truth).forEach((p) => dot(p[0], p[1], 7, "#888", false));
    rows(m.measured).forEach((p) => dot(p[0], p[1], 4, "#4cf", true));
    rows(m.estimate).forEach((p) => { dot(p[0], p[1], 9, "#fd4", false); heading(p, "#fd4"); });
    rows(m.reference).forEach((p, i) => {
      dot(p[0], p[1], 5, "#6f6", false);
      if (p[0] !== null) { const [u, v] = toCanvas(p[0], p[1]); ctx.fillStyle = "#6f6"; ctx.font = "11px sans-serif"; ctx.fillText(String(i + 1) + (m.held && m.held[i] ? " held" : ""), u + 7, v - 7); }
    });
    rows(m.points).forEach((p, i) => {
      if (!p || p[0] === null) return;
      dot(p[0], p[1], 3, "#f5f", true);
      const a = m.amplitudes && m.amplitudes[i];
      if (a !== null && a !== undefined) { const [u, v] = toCanvas(p[0], p[1]); ctx.fillStyle = "#f5f"; ctx.fillText(a + " Pa", u + 6, v + 12); }
    });
    rows(m.second).forEach((p) => { if (p && p[0] !== null) dot(p[0], p[1], 5, "#f5f", false); });  // second foci: rings
    if (m.estopped) { ctx.fillStyle = "rgba(200,0,0,0.8)"; ctx.font = "bold 28px sans-serif"; ctx.fillText("EMERGENCY STOP: OUTPUTS OFF", 40, 40); }
    const now = performance.now();
    if (S.replay || now - (S.plotted || 0) > 200) {  // the plots at 5 Hz: enough to read, lighter to draw
      S.plotted = now;
      plot($("plot-error"), S.replay ? S.replay.error_mm : S.errors, "#6f6", S.replay ? S.replayFrame && S.replayFrame.k : null);
      plot($("plot-compute"), S.replay ? S.replay.compute_ms : S.computes, "#fd4", S.replay ? S.replayFrame && S.replayFrame.k : null, 40);
    }
  }
  function plot(cv, data, color, mark, line) {
    const c = cv.getContext("2d"), W = cv.width, H = cv.height;
    c.fillStyle = "#0d0f12"; c.fillRect(0, 0, W, H);
    const vals = data.filter((v) => v !== null);
    if (!vals.length) return;
    let hi = Math.max(...vals, line || 0) * 1.1 || 1;
    c.strokeStyle = color; c.lineWidth = 1; c.beginPath();
    let started = false;
    data.forEach((v, i) => {
      if (v === null) { started = false; return; }
      const x = i * W / Math.max(data.length - 1, 1), y = H - v / hi * H;
      started ? c.lineTo(x, y) : c.moveTo(x, y); started = true;
    });
    c.stroke();
    if (line) { c.strokeStyle = "#a33"; c.beginPath(); c.moveTo(0, H - line / hi * H); c.lineTo(W, H - line / hi * H); c.stroke(); }
    if (mark !== null && mark !== undefined) { const x = mark * W / Math.max(data.length - 1, 1); c.strokeStyle = "#fff"; c.beginPath(); c.moveTo(x, 0); c.lineTo(x, H); c.stroke(); }
    c.fillStyle = "#aab"; c.font = "10px sans-serif"; c.fillText(hi.toFixed(1), 2, 10);
    c.fillText("last " + (vals[vals.length - 1]).toFixed(2), W - 70, 10);
  }
  function drawSlice() {
    // drawn as the view shows the pool (through the camera's homography), over the slice's square
    const s = S.slice, cv = $("slice"), c = cv.getContext("2d");
    if (!S.H) return;
    const W = cv.width, Hh = cv.height, img = c.createImageData(W, Hh), hi = Math.max(s.max, 1);
    const [x0, y0] = toCanvas(-s.half_width, -s.half_width), [x1, y1] = toCanvas(s.half_width, s.half_width);
    const left = Math.min(x0, x1), top = Math.min(y0, y1), sw = Math.abs(x1 - x0), sh = Math.abs(y1 - y0);
    for (let j = 0; j < Hh; j++) for (let i = 0; i < W; i++) {
      const [x, y] = toWorld(left + (i + 0.5) * sw / W, top + (j + 0.5) * sh / Hh);
      const q = Math.round((x + s.half_width) / (2 * s.half_width) * (s.size - 1));
      const r = Math.round((y + s.half_width) / (2 * s.half_width) * (s.size - 1));
      const o = (j * W + i) * 4;
      const v = q >= 0 && q < s.size && r >= 0 && r < s.size ? s.values[r * s.size + q] / hi : 0;
      img.data[o] = 255 * Math.min(1, 2 * v); img.data[o + 1] = 255 * Math.max(0, 2 * v - 1); img.data[o + 2] = 80 * (1 - v); img.data[o + 3] = 255;
    }
    c.putImageData(img, 0, 0);
    $("slice-max").textContent = ` max ${Math.round(s.max)} Pa (period ${s.k})`;
  }

  // ---- calibration and replay
  function showCalibration(r) {
    S.cal = r;
    $("cal-result").textContent = `${r.dots.length} dots found; residual RMS ${r.rms_mm.toFixed(3)} mm, max ${r.max_mm.toFixed(3)} mm` + (r.simulated ? " (simulated plate)" : "");
    const cv = $("cal-view"); cv.hidden = false;
    const c = cv.getContext("2d"), img = new Image();
    img.onload = () => {
      c.drawImage(img, 0, 0, cv.width, cv.height);
      const sx = cv.width / r.width, sy = cv.height / r.height;
      c.strokeStyle = "#0c0"; c.lineWidth = 1.5;
      r.dots.forEach(([u, v]) => { c.beginPath(); c.arc(u * sx, v * sy, 3, 0, 2 * Math.PI); c.stroke(); });
    };
    img.src = "data:image/jpeg;base64," + r.image;
    $("cal-save").disabled = false;
  }
  function openReplay(r) {
    S.replay = r;
    const tl = $("timeline"); tl.max = String(r.periods - 1); tl.value = "0"; tl.disabled = false;
    send({ type: "replay_seek", k: 0 });
    say(`replaying ${r.path}: ${r.periods} periods; drag the timeline`);
  }

  // ---- operator input
  function mine() { return S.status.holder && S.status.holder === S.client; }
  function pointerTarget(ev, always) {
    const rect = view.getBoundingClientRect();
    const [x, y] = toWorld((ev.clientX - rect.left) * view.width / rect.width, (ev.clientY - rect.top) * view.height / rect.height);
    if ($("point-mode").checked) send({ type: "point", x: x, y: y, amplitude: Number($("amp").value) });
    else { S.lastTarget = [x, y]; send({ type: "target", object: Number($("object").value), x: x, y: y }); }
  }
  view.addEventListener("mousedown", (ev) => { S.dragging = true; pointerTarget(ev); });
  view.addEventListener("mousemove", (ev) => {
    const now = performance.now();
    if (S.dragging && now - S.lastDrag > 80) { S.lastDrag = now; pointerTarget(ev); }
  });
  window.addEventListener("mouseup", () => { S.dragging = false; });
  $("take").onclick = () => send({ type: "take", token: $("token").value || null });
  $("release").onclick = () => send({ type: "release" });
  $("estop").onclick = () => send({ type: "estop" });
  $("estop-clear").onclick = () => send({ type: "estop_clear" });
  $("start").onclick = () => send({ type: "start", task: $("task").value, objects: Number($("objects").value),
    trajectory: $("start-trajectory").value, period: Number($("period").value), mode: $("start-mode").value, formation: $("formation").value });
  $("stop").onclick = () => send({ type: "stop" });
  $("release-targets").onclick = () => send({ type: "release_targets" });
  $("apply-trajectory").onclick = () => send({ type: "trajectory", name: $("trajectory").value, period: Number($("period").value) });
  $("apply-mode").onclick = () => send({ type: "mode", mode: $("mode").value });
  $("point-mode").onchange = () => { if (!$("point-mode").checked) send({ type: "point_off" }); };
  $("amp").oninput = () => { $("amp-value").textContent = $("amp").value + " Pa"; };
  $("calibrate").onclick = () => { say("calibrating..."); send({ type: "calibrate" }); };
  $("cal-save").onclick = () => send({ type: "calibration_save", path: $("cal-name").value });
  $("replay-open").onclick = () => send({ type: "replay_open", path: $("logs").value });
  $("replay-close").onclick = () => { S.replay = null; S.dirty = true; S.replayFrame = null; $("timeline").disabled = true; send({ type: "replay_close" }); say("live view"); };
  $("timeline").oninput = () => send({ type: "replay_seek", k: Number($("timeline").value) });

  S.toCanvas = toCanvas; S.toWorld = toWorld;
  window.acoumanConsole = S;  // for tests and for a look from the browser's developer tools
  connect();
  requestAnimationFrame(draw);
})();
