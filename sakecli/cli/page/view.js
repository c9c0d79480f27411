
(function () {
  "use strict";
  const marks = window.sakeMarks = {script: performance.now()};  // ms from navigation, for benchmarks
  const D = JSON.parse(document.getElementById("sake-data").textContent);
  const fig = JSON.parse(document.getElementById("sake-figure").textContent);
  marks.parsed = performance.now();
  const gd = document.getElementById("sake-plot");
  const TYPES = {f4: Float32Array, f8: Float64Array, i1: Int8Array, u1: Uint8Array, i2: Int16Array,
                 u2: Uint16Array, i4: Int32Array, u4: Uint32Array};
  function bytes(s) {
    const bin = atob(s), out = new Uint8Array(bin.length);
    for (let i = 0; i < bin.length; i++) out[i] = bin.charCodeAt(i);
    return out;
  }
  function typed(s, T) { return new T(bytes(s).buffer); }
  async function gunzip(s, T) {
    const stream = new Blob([bytes(s)]).stream().pipeThrough(new DecompressionStream("gzip"));
    return new T(await new Response(stream).arrayBuffer());
  }
  // plotly's base64 arrays as typed arrays, so that the page and plotly share them
  function decode(v) {
    if (v && typeof v === "object" && !Array.isArray(v)) {
      if (typeof v.bdata === "string" && TYPES[v.dtype] && !v.shape) return typed(v.bdata, TYPES[v.dtype]);
      for (const k of Object.keys(v)) v[k] = decode(v[k]);
    } else if (Array.isArray(v)) { for (let i = 0; i < v.length; i++) v[i] = decode(v[i]); }
    return v;
  }
  fig.data = decode(fig.data);
  if (D.deform) document.getElementById("sake-side").style.display = "none";
  const notes = document.getElementById("sake-notes");
  for (const line of D.notes || []) { const div = document.createElement("div"); div.textContent = line; notes.appendChild(div); }
  const main = fig.data[0], three = D.dim === 3;
  const rows = D.rows ? typed(D.rows, Int32Array) : null;
  const marked = D.marked ? typed(D.marked, Int32Array) : new Int32Array(0);
  const colors = {};
  for (const k of Object.keys(D.colors || {})) colors[k] = typed(D.colors[k], Float32Array);
  let neighbors = null, members = new Int32Array(0);
  const esc = s => String(s).replace(/[&<>"]/g, c => ({"&": "&amp;", "<": "&lt;", ">": "&gt;", '"': "&quot;"}[c]));
  const fmt = v => (v === undefined || v === null || Number.isNaN(v)) ? "n/a" : Number(v).toPrecision(4);

  // the drawn row of a hovered or clicked point
  function drawnRow(pt) {
    if (pt.curveNumber === 0) return pt.pointNumber;
    if (pt.curveNumber === 1) return marked[pt.pointNumber];
    if (pt.curveNumber === 2) return members[pt.pointNumber];
    return -1;
  }
  function describe(s) {
    const index = rows ? rows[s] : s;
    const lines = ["index " + index];
    if (D.names) lines.push("name " + esc(D.names[s]));
    const c = [main.x[s], main.y[s]].concat(three ? [main.z[s]] : []);
    lines.push("coordinates " + c.map(fmt).join(", "));
    if (colors.distortion) lines.push("distortion " + fmt(colors.distortion[s]));
    if (D.color !== "distortion" && colors[D.color]) lines.push(esc(D.color) + " " + fmt(colors[D.color][s]));
    return lines;
  }
  function onHover(ev) {
    if (D.deform || !ev.points || !ev.points.length) return;
    const s = drawnRow(ev.points[0]);
    if (s < 0) return;
    const box = document.getElementById("sake-hover-text");
    box.innerHTML = describe(s).map(l => "<div>" + l + "</div>").join("");
    box.dataset.row = String(s);
    box.dataset.index = String(rows ? rows[s] : s);
    const img = document.getElementById("sake-thumb");
    const uri = D.thumbnails ? D.thumbnails[s] : null;
    if (uri) { img.src = uri; img.style.display = "block"; img.dataset.row = String(s); }
    else { img.removeAttribute("src"); img.style.display = "none"; delete img.dataset.row; }
  }
  function select(s) {
    const out = document.getElementById("sake-selection");
    let list = [s];
    if (neighbors) {
      list = [];
      for (let j = 0; j <= D.K; j++) { const m = neighbors[s * (D.K + 1) + j]; if (m >= 0) list.push(m); }
    }
    members = Int32Array.from(list);
    const pick = a => Float32Array.from(members, m => a[m]);
    const upd = {x: [pick(main.x)], y: [pick(main.y)]};
    if (three) upd.z = [pick(main.z)];
    Plotly.restyle(gd, upd, [2]);
    out.dataset.count = String(members.length);
    out.dataset.row = String(s);
    const index = rows ? rows[s] : s;
    out.textContent = neighbors
      ? "point " + index + ": " + members.length + " of its K + 1 = " + (D.K + 1) + " neighbourhood members highlighted"
        + (members.length < D.K + 1 ? " (the others are not drawn, or it is a placed point)" : "")
      : "point " + index + " (no neighbourhoods in this view)";
  }
  function onClick(ev) {
    if (D.deform || !ev.points || !ev.points.length) return;
    const s = drawnRow(ev.points[0]);
    if (s >= 0) window.sake.select(s);
  }
  function colorSelector() {
    const sel = document.getElementById("sake-color");
    const keys = Object.keys(colors);
    if (!keys.length) { document.getElementById("sake-color-label").style.display = "none"; return; }
    for (const k of keys) { const o = document.createElement("option"); o.value = k; o.textContent = k; sel.appendChild(o); }
    sel.value = D.color;
    sel.addEventListener("change", () => {
      D.color = sel.value;
      Plotly.restyle(gd, {"marker.color": [colors[sel.value]], "marker.colorbar.title.text": sel.value}, [0]);
    });
  }
  function checkPanel() {
    const C = D.checks, el = document.getElementById("sake-check");
    if (!C) return;
    let h = "<table><tr><td>figure</td><td>value</td><td>limit</td></tr>";
    for (const [name, v, lim, bad] of C.rows)
      h += "<tr" + (bad ? ' class="bad"' : "") + "><td>" + esc(name) + "</td><td>" + fmt(v) + "</td><td>" + fmt(lim) + "</td></tr>";
    for (const [name, v] of C.extra) h += "<tr><td>" + esc(name) + "</td><td>" + fmt(v) + "</td><td></td></tr>";
    h += "</table>";
    h += C.failures.length ? C.failures.map(f => '<div class="bad">' + esc(f) + "</div>").join("")
                           : "<div>passed</div>";
    h += "<div>marked: " + marked.length + " drawn points with distortion &ge; log 2 / 2 (every folded point)</div>";
    el.innerHTML = h;
  }
  // the pixel position of a drawn row inside the plot element (2-D), for tests and tools
  function pixelOf(s) {
    const fl = gd._fullLayout;
    return [fl.xaxis._offset + fl.xaxis.l2p(main.x[s]), fl.yaxis._offset + fl.yaxis.l2p(main.y[s])];
  }
  // a frames run: the slider and the play button move the deformed panel's shape and handles
  let frameData = null, playing = null;
  function showFrame(k) {
    const F = D.frames, n = F.n;
    k = Math.max(1, Math.min(F.count, Math.round(k)));
    const base = (k - 1) * n * 3, xyz = [new Float32Array(n), new Float32Array(n), new Float32Array(n)];
    for (let i = 0; i < n; i++)
      for (let a = 0; a < 3; a++) xyz[a][i] = F.lo[a] + F.scale[a] * frameData[base + 3 * i + a];
    const traces = [F.shape_trace], upd = {x: [xyz[0]], y: [xyz[1]], z: [xyz[2]]};
    for (const [trace, rows] of handleRows) {
      traces.push(trace);
      for (let a = 0; a < 3; a++) upd["xyz"[a]].push(Float32Array.from(rows, r => xyz[a][r]));
    }
    const label = "frame " + k + " of " + F.count;
    document.getElementById("sake-frame").value = String(k);
    document.getElementById("sake-frame-label").textContent = label;
    window.sake.frame = k;
    return Plotly.restyle(gd, upd, traces).then(() => Plotly.relayout(gd, {"annotations[1].text": label}));
  }
  let handleRows = [];
  function timeline(q) {
    frameData = q;
    marks.frames = performance.now();
    handleRows = D.frames.handle_traces.map(([trace, rows]) => [trace, typed(rows, Int32Array)]);
    const bar = document.getElementById("sake-timeline"), slider = document.getElementById("sake-frame");
    const button = document.getElementById("sake-play");
    bar.style.display = "flex";
    slider.max = String(D.frames.count);
    document.getElementById("sake-frame-label").textContent = "frame 1 of " + D.frames.count;
    slider.addEventListener("input", () => { stop(); showFrame(Number(slider.value)); });
    function stop() { if (playing) { clearTimeout(playing); playing = null; button.textContent = "play"; } }
    function tick() {
      const next = window.sake.frame >= D.frames.count ? 1 : window.sake.frame + 1;
      showFrame(next).then(() => { if (playing) playing = setTimeout(tick, 1000 / D.frames.fps); });
    }
    button.addEventListener("click", () => {
      if (playing) { stop(); return; }
      button.textContent = "pause";
      playing = setTimeout(tick, 0);
    });
  }
  const config = {responsive: true, displaylogo: false, scrollZoom: true};
  marks.decoded = performance.now();
  Plotly.newPlot(gd, fig.data, fig.layout, config).then(() => {
    marks.plotted = performance.now();
    gd.on("plotly_hover", onHover);
    gd.on("plotly_click", onClick);
    colorSelector();
    checkPanel();
    // the neighbourhoods are decoded once the figure is up; a click before that waits for them
    const loaded = D.neighbors ? gunzip(D.neighbors, Int32Array).then(a => { neighbors = a; marks.neighbors = performance.now(); })
                   : D.frames ? gunzip(D.frames.positions, Uint16Array).then(timeline)
                   : Promise.resolve();
    window.sake = {data: D, gd: gd, pixelOf: pixelOf, loaded: loaded, frame: 1,
                   select: s => loaded.then(() => select(s)),
                   showFrame: k => loaded.then(() => showFrame(k))};
    requestAnimationFrame(() => requestAnimationFrame(() => {
      window.sakeReady = performance.now();
      document.body.dataset.ready = "1";
    }));
  }).catch(err => { console.error("sake view: " + err); });
})();
