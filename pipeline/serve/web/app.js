// The forecast service's web map: the route's region from GET /routes, a forecast from POST /forecast drawn as
// Leaflet layers (no basemap: the region's box, the destination and a graticule), the altitude band as SVG.
// For tests: window.lastForecast, window.lastRequest, window.drawnFeatures(), document.body.dataset.state.
"use strict";

(function () {
  const $ = (id) => document.getElementById(id);
  const setState = (s) => { document.body.dataset.state = s; };
  const SVG_NS = "http://www.w3.org/2000/svg";
  const STYLE = {
    lateral_corridor_p10_p90: { stroke: false, fillColor: "#f39c12", fillOpacity: 0.4 },
    runs: { color: "#2f6fbd", weight: 0.7, opacity: 0.35 },
    track: { color: "#d35400", weight: 3, opacity: 0.95 },
  };
  const POINT_STYLE = {
    start: { radius: 6, color: "#111", weight: 2, fillColor: "#fff", fillOpacity: 1 },
    predicted_arrival: { radius: 7, color: "#7b241c", weight: 2, fillColor: "#e74c3c", fillOpacity: 1 },
  };
  const DRAW_ORDER = ["lateral_corridor_p10_p90", "runs", "track", "start", "predicted_arrival"];

  const map = L.map("map", { zoomSnap: 0.25, attributionControl: false });
  L.control.scale({ imperial: false, position: "bottomright" }).addTo(map);
  const regionLayer = L.layerGroup().addTo(map);
  const forecastLayer = L.featureGroup().addTo(map);
  const labelLayer = L.layerGroup().addTo(map);
  map.on("moveend zoomend resize", () => labelGraticule());
  const pendingStart = L.circleMarker([0, 0], { radius: 5, color: "#111", weight: 1, dashArray: "2 2",
    fillOpacity: 0, interactive: false });
  let routes = [];

  window.lastForecast = null;
  window.lastRequest = null;
  window.lastError = null;
  // The GeoJSON of every layer drawn for the forecast, from the layers themselves (full precision).
  window.drawnFeatures = function () {
    const out = [];
    forecastLayer.eachLayer((layer) => {
      const g = layer.toGeoJSON(false);
      if (g.type === "FeatureCollection") out.push(...g.features); else out.push(g);
    });
    return out;
  };

  // ---- the region: box, destination, graticule ------------------------------------------------------------
  function graticuleStep(spanDeg) {
    for (const step of [0.1, 0.25, 0.5, 1, 2, 5, 10]) if (spanDeg / step <= 12) return step;
    return 20;
  }

  let graticule = null;  // {step, lon0, lon1, lat0, lat1} of the route's region

  function drawRegion(route) {
    regionLayer.clearLayers();
    const b = route.bbox;
    const step = graticuleStep(Math.max(b.lon_max - b.lon_min, b.lat_max - b.lat_min));
    const pad = 4 * step;
    graticule = { step, lon0: Math.floor((b.lon_min - pad) / step) * step, lon1: Math.ceil((b.lon_max + pad) / step) * step,
      lat0: Math.floor((b.lat_min - pad) / step) * step, lat1: Math.ceil((b.lat_max + pad) / step) * step };
    const g = graticule, line = { color: "#c3ccd6", weight: 1, interactive: false };
    for (let x = g.lon0; x <= g.lon1 + 1e-9; x += step) regionLayer.addLayer(L.polyline([[g.lat0, x], [g.lat1, x]], line));
    for (let y = g.lat0; y <= g.lat1 + 1e-9; y += step) regionLayer.addLayer(L.polyline([[y, g.lon0], [y, g.lon1]], line));
    regionLayer.addLayer(L.rectangle([[b.lat_min, b.lon_min], [b.lat_max, b.lon_max]],
      { color: "#c0392b", weight: 1.5, dashArray: "6 4", fill: false, interactive: false }));
    if (Number.isFinite(route.destination_lat_deg) && Number.isFinite(route.destination_lon_deg)) {
      const dest = L.circleMarker([route.destination_lat_deg, route.destination_lon_deg],
        { radius: 5, color: "#7b241c", weight: 2, fillColor: "#fff", fillOpacity: 1, interactive: false });
      dest.bindTooltip(route.destination, { permanent: true, direction: "top", offset: [0, -6], className: "dest-label" });
      regionLayer.addLayer(dest);
    }
    map.fitBounds([[b.lat_min, b.lon_min], [b.lat_max, b.lon_max]], { padding: [20, 20], animate: false });
    labelGraticule();
  }

  // The graticule's degrees along the visible map's bottom and left edges, redone after each move.
  function labelGraticule() {
    labelLayer.clearLayers();
    if (!graticule) return;
    const g = graticule, v = map.getBounds(), fmt = (d) => String(Number(d.toFixed(2))) + "°";
    const px = map.getSize(), south = map.containerPointToLatLng([0, px.y - 28]).lat;
    const west = map.containerPointToLatLng([4, 0]).lng;
    const label = (latlng, text, anchor) => labelLayer.addLayer(L.marker(latlng, { interactive: false, keyboard: false,
      icon: L.divIcon({ className: "graticule-label", html: text, iconSize: null, iconAnchor: anchor }) }));
    for (let x = g.lon0; x <= g.lon1 + 1e-9; x += g.step) if (x > v.getWest() && x < v.getEast()) label([south, x], fmt(x), [-3, 0]);
    for (let y = g.lat0; y <= g.lat1 + 1e-9; y += g.step) if (y > v.getSouth() && y < v.getNorth()) label([y, west], fmt(y), [0, 14]);
  }

  function describeRoute(route) {
    const from = route.origin ? route.origin : "any origin";
    const clusters = (route.clusters || []).map((c) => `${c.name || c.key} (${c.n_flights} flights)`).join(", ");
    const p = (route.clusters && route.clusters[0] && route.clusters[0].policy) || route.one_policy || {};
    const trained = p.preset ? ` Policies: preset ${p.preset}, ${p.iterations} iterations.` : "";
    $("route-info").textContent = `${from} → ${route.destination}. Inputs: ${route.inputs}` +
      `${route.needs_metar ? " (METAR needed)" : ""}. Clusters: ${clusters || "none"}.${trained}`;
  }

  // ---- the form ---------------------------------------------------------------------------------------------
  const FIELDS = ["time", "lon_deg", "lat_deg", "alt_m", "elapsed_s", "metar", "runs", "seed", "setting", "estimator"];

  // The setting and track choices the route's models offer, as /routes lists them.
  function fillChoices(route) {
    const fill = (id, values, first) => {
      const sel = $(id);
      sel.replaceChildren();
      if (first) sel.append(new Option(first.text, first.value));
      for (const v of values || []) sel.append(new Option(v, v));
    };
    fill("setting", route.settings, null);
    fill("estimator", route.estimators, { text: "evaluated best", value: "" });
  }

  function fillExample(route) {
    const ex = route.example || {};
    for (const f of FIELDS) $(f).value = ex[f] === undefined || ex[f] === null ? "" : String(ex[f]);
    if (!ex.setting && route.settings && route.settings.length) $("setting").value = route.settings[0];
    $("features").value = ex.features ? JSON.stringify(ex.features) : "";
    showPendingStart();
  }

  function showPendingStart() {
    const lon = parseFloat($("lon_deg").value), lat = parseFloat($("lat_deg").value);
    if (Number.isFinite(lon) && Number.isFinite(lat)) pendingStart.setLatLng([lat, lon]).addTo(map);
    else pendingStart.remove();
  }

  // A number where the text is one, else the text as typed, so that the service names the field it rejects.
  function numberOrText(text) {
    const t = text.trim();
    if (t === "") return undefined;
    const v = Number(t);
    return Number.isFinite(v) ? v : t;
  }

  function requestBody() {
    const body = { route: $("route").value, time: $("time").value.trim() };
    for (const f of ["lon_deg", "lat_deg", "alt_m", "elapsed_s", "runs", "seed"]) {
      const v = numberOrText($(f).value);
      if (v !== undefined) body[f] = v;
    }
    const metar = $("metar").value.trim();
    if (metar) body.metar = metar;
    const features = $("features").value.trim();
    if (features) {
      try { body.features = JSON.parse(features); } catch (e) { body.features = features; }
    }
    body.setting = $("setting").value;
    if ($("estimator").value) body.estimator = $("estimator").value;
    return body;
  }

  // ---- errors -----------------------------------------------------------------------------------------------
  function errorText(status, payload) {
    const detail = payload && payload.detail !== undefined ? payload.detail : payload;
    if (Array.isArray(detail)) {
      return detail.map((d) => {
        const loc = (d.loc || []).filter((p) => p !== "body").join(".");
        const msg = String(d.msg);
        return loc && !msg.startsWith(loc) ? `${loc}: ${msg}` : msg;
      }).join("\n");
    }
    if (typeof detail === "string") return detail;
    return `HTTP ${status}: ${JSON.stringify(detail)}`;
  }

  function showError(text) {
    $("error").textContent = text;
    $("error").hidden = false;
    setState("error");
  }

  // ---- drawing ----------------------------------------------------------------------------------------------
  function clearForecast() {
    forecastLayer.clearLayers();
    $("alt-chart").replaceChildren();
    $("result").hidden = true;
    $("error").hidden = true;
  }

  function drawForecast(fc) {
    const byKind = {};
    for (const f of fc.features || []) byKind[f.properties && f.properties.kind] = f;
    const kinds = DRAW_ORDER.filter((k) => byKind[k]).concat(Object.keys(byKind).filter((k) => !DRAW_ORDER.includes(k)));
    for (const kind of kinds) {
      forecastLayer.addLayer(L.geoJSON(byKind[kind], {
        interactive: false,
        style: () => STYLE[kind] || { color: "#555", weight: 1 },
        pointToLayer: (f, latlng) => L.circleMarker(latlng, { ...(POINT_STYLE[kind] || { radius: 4 }), interactive: false }),
      }));
    }
    const track = byKind.track;
    if (track) {
      drawAltitude(track);
      describeForecast(track.properties, byKind.predicted_arrival);
    }
    pendingStart.remove();
    if (forecastLayer.getLayers().length) {  // clear of the result box over the map's top
      map.fitBounds(forecastLayer.getBounds(), { paddingTopLeft: [30, $("result").offsetHeight + 20],
        paddingBottomRight: [30, 30], maxZoom: 10, animate: false });
    }
  }

  function describeForecast(p, arrival) {
    const a = (arrival && arrival.properties) || p;
    const spreadMin = (Date.parse(a.eta_p90) - Date.parse(a.eta_p10)) / 60000;
    $("eta").textContent = `ETA ${a.eta}, 10–90 %: ${a.eta_p10} – ${a.eta_p90} (${spreadMin.toFixed(1)} min)`;
    const prob = p.cluster_probability === null || p.cluster_probability === undefined
      ? "" : ` (p = ${Number(p.cluster_probability).toFixed(2)})`;
    const reached = p.reached_fraction === undefined ? "" : `, ${Math.round(100 * p.reached_fraction)} % reached`;
    $("summary").textContent = `${p.setting}, cluster ${p.cluster}${prob}; track: ${p.estimator}; ` +
      `${p.n_runs} runs${reached}.`;
    $("notes").replaceChildren(...(p.notes || []).map((n) => {
      const li = document.createElement("li");
      li.textContent = n;
      return li;
    }));
    $("result").hidden = false;
  }

  function niceStep(span, ticks) {
    const raw = span / Math.max(ticks, 1);
    const mag = Math.pow(10, Math.floor(Math.log10(raw)));
    for (const m of [1, 2, 5, 10]) if (raw <= m * mag) return m * mag;
    return 10 * mag;
  }

  function svg(tag, attrs, text) {
    const el = document.createElementNS(SVG_NS, tag);
    for (const [k, v] of Object.entries(attrs)) el.setAttribute(k, v);
    if (text !== undefined) el.textContent = text;
    return el;
  }

  function drawAltitude(track) {
    const chart = $("alt-chart");
    chart.replaceChildren();
    const p = track.properties;
    const alt = track.geometry.coordinates.map((c) => c[2]);
    const t0 = Date.parse(p.times[0]);
    const minutes = p.times.map((t) => (Date.parse(t) - t0) / 60000);
    const lo = p.alt_p10_m, hi = p.alt_p90_m;
    const W = chart.clientWidth || 800, H = chart.clientHeight || 165;
    const m = { left: 48, right: 12, top: 8, bottom: 22 };
    chart.setAttribute("viewBox", `0 0 ${W} ${H}`);
    const xMax = Math.max(minutes[minutes.length - 1], 1e-6);
    const yMax = Math.max(...hi, ...alt) * 1.05, yMin = Math.min(0, ...lo);
    const x = (v) => m.left + (v / xMax) * (W - m.left - m.right);
    const y = (v) => H - m.bottom - ((v - yMin) / (yMax - yMin || 1)) * (H - m.top - m.bottom);
    const xs = niceStep(xMax, 8), ys = niceStep(yMax - yMin, 4);
    for (let v = 0; v <= xMax + 1e-9; v += xs) {
      chart.append(svg("line", { class: "grid", x1: x(v), x2: x(v), y1: m.top, y2: H - m.bottom }));
      chart.append(svg("text", { x: x(v), y: H - 6, "text-anchor": "middle" }, `${Math.round(v)}`));
    }
    for (let v = Math.ceil(yMin / ys) * ys; v <= yMax + 1e-9; v += ys) {
      chart.append(svg("line", { class: "grid", x1: m.left, x2: W - m.right, y1: y(v), y2: y(v) }));
      chart.append(svg("text", { x: m.left - 4, y: y(v) + 3, "text-anchor": "end" }, `${Math.round(v)}`));
    }
    chart.append(svg("path", { class: "axis", d: `M${m.left},${m.top}V${H - m.bottom}H${W - m.right}` }));
    const upper = minutes.map((v, i) => `${x(v).toFixed(1)},${y(hi[i]).toFixed(1)}`);
    const lower = minutes.map((v, i) => `${x(v).toFixed(1)},${y(lo[i]).toFixed(1)}`).reverse();
    chart.append(svg("path", { class: "band", d: `M${upper.join("L")}L${lower.join("L")}Z` }));
    chart.append(svg("path", { class: "track",
      d: "M" + minutes.map((v, i) => `${x(v).toFixed(1)},${y(alt[i]).toFixed(1)}`).join("L") }));
  }

  // ---- wiring -----------------------------------------------------------------------------------------------
  async function submit(ev) {
    ev.preventDefault();
    const body = requestBody();
    window.lastRequest = body;
    window.lastForecast = null;
    window.lastError = null;
    clearForecast();
    setState("loading");
    $("submit").disabled = true;
    try {
      const r = await fetch("forecast", { method: "POST", headers: { "Content-Type": "application/json" },
        body: JSON.stringify(body) });
      const text = await r.text();
      let payload;
      try { payload = JSON.parse(text); } catch (e) { payload = text; }
      if (!r.ok) {
        window.lastError = { status: r.status, detail: payload && payload.detail !== undefined ? payload.detail : payload };
        showError(errorText(r.status, payload));
        return;
      }
      window.lastForecast = payload;
      drawForecast(payload);
      setState("drawn");
    } catch (e) {
      window.lastError = { status: 0, detail: String(e) };
      showError(`the service did not answer: ${e}`);
    } finally {
      $("submit").disabled = false;
    }
  }

  function selectRoute(name) {
    const route = routes.find((r) => r.name === name);
    if (!route) return;
    clearForecast();
    drawRegion(route);
    describeRoute(route);
    fillChoices(route);
    fillExample(route);
  }

  async function init() {
    setState("loading");
    try {
      const r = await fetch("routes");
      if (!r.ok) throw new Error(`GET /routes answered ${r.status}`);
      routes = await r.json();
    } catch (e) {
      showError(`could not load the routes: ${e.message || e}`);
      return;
    }
    if (!routes.length) { showError("the service knows no route"); return; }
    $("route").replaceChildren(...routes.map((rt) => new Option(rt.name, rt.name)));
    $("route").addEventListener("change", () => selectRoute($("route").value));
    $("reset").addEventListener("click", () => selectRoute($("route").value));
    $("form").addEventListener("submit", submit);
    for (const f of ["lon_deg", "lat_deg"]) $(f).addEventListener("input", showPendingStart);
    map.on("click", (e) => {
      $("lon_deg").value = String(Number(e.latlng.lng.toFixed(4)));
      $("lat_deg").value = String(Number(e.latlng.lat.toFixed(4)));
      showPendingStart();
    });
    selectRoute(routes[0].name);
    setState("ready");
  }

  init();
})();
