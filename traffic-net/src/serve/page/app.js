// The live page: camera as MJPEG, the map drawn from /api/events, counts and health polled.
// Everything comes from this server; the token (if any) rides along as ?token= because an
// <img> and an EventSource cannot send an Authorization header.
"use strict";

const token = new URLSearchParams(location.search).get("token");
const q = token ? "?token=" + encodeURIComponent(token) : "";
const $ = (id) => document.getElementById(id);

const TAIL_POINTS = 30;
const MAX_EVENTS = 50;
const COLOURS = { collision_risk: "#ff4fd8", speeding: "#ff4040", congested: "#ffa726",
  parked: "#4fa3ff", moving: "#3ccf7a" };

let status = null;
let background = null;
let roadUsers = [];
const tails = new Map();
let lastFrames = -1;
let stalledPolls = 0;
const previousCounts = new Map();

function colour(ru) {
  for (const s of ["collision_risk", "speeding", "congested", "parked"]) {
    if (ru.states.includes(s)) return COLOURS[s];
  }
  return COLOURS.moving;
}

async function getJson(path) {
  const r = await fetch(path + q, { cache: "no-store" });
  if (!r.ok) throw new Error(path + ": " + r.status);
  return r.json();
}

function toMap(p) {
  const k = status.map_scale / status.metres_per_pixel;
  return [p[0] * k, p[1] * k];
}

function drawMap() {
  const canvas = $("map");
  const ctx = canvas.getContext("2d");
  if (background) ctx.drawImage(background, 0, 0);
  else { ctx.fillStyle = "#333"; ctx.fillRect(0, 0, canvas.width, canvas.height); }
  let shown = 0;
  const ids = [];
  // Canvas pixels per screen pixel: labels and lines keep their size however the map is scaled.
  const px = canvas.clientWidth ? canvas.width / canvas.clientWidth : 1;
  ctx.lineWidth = 2 * px;
  ctx.font = Math.round(12 * px) + "px system-ui, sans-serif";
  for (const ru of roadUsers) {
    if (!ru.position_m) continue;
    shown++;
    ids.push(ru.id);
    const c = colour(ru);
    const tail = tails.get(ru.id) || [];
    if (tail.length > 1) {
      ctx.strokeStyle = c; ctx.globalAlpha = 0.6; ctx.beginPath();
      tail.forEach((p, i) => { const m = toMap(p); i ? ctx.lineTo(m[0], m[1]) : ctx.moveTo(m[0], m[1]); });
      ctx.stroke(); ctx.globalAlpha = 1;
    }
    const at = toMap(ru.position_m);
    if (ru.footprint_m) {
      const pts = ru.footprint_m.map(toMap);
      ctx.fillStyle = c; ctx.globalAlpha = 0.7; ctx.beginPath();
      pts.forEach((p, i) => (i ? ctx.lineTo(p[0], p[1]) : ctx.moveTo(p[0], p[1])));
      ctx.closePath(); ctx.fill(); ctx.globalAlpha = 1;
      // The front edge in white, so the heading reads at a glance.
      ctx.strokeStyle = "#fff"; ctx.beginPath(); ctx.moveTo(pts[0][0], pts[0][1]);
      ctx.lineTo(pts[1][0], pts[1][1]); ctx.stroke();
    } else {
      ctx.fillStyle = c; ctx.fillRect(at[0] - 3 * px, at[1] - 3 * px, 6 * px, 6 * px);
    }
    const speed = ru.speed_kmh == null ? "" : " " + Math.round(ru.speed_kmh) + " km/h";
    const label = ru.id + " " + ru.class + speed;
    ctx.fillStyle = "rgba(0,0,0,0.6)";
    ctx.fillRect(at[0] + 6 * px, at[1] - 18 * px, ctx.measureText(label).width + 6 * px, 15 * px);
    ctx.fillStyle = c; ctx.fillText(label, at[0] + 9 * px, at[1] - 6 * px);
  }
  $("map-count").textContent = shown;
  $("map-ids").textContent = ids.join(",");
}

function onFrame(message) {
  roadUsers = message.road_users;
  const live = new Set();
  for (const ru of roadUsers) {
    live.add(ru.id);
    if (!ru.position_m) continue;
    const t = tails.get(ru.id) || [];
    t.push(ru.position_m);
    if (t.length > TAIL_POINTS) t.shift();
    tails.set(ru.id, t);
  }
  for (const id of tails.keys()) if (!live.has(id)) tails.delete(id);
  if (status && status.metres_per_pixel) drawMap();
}

function eventText(m) {
  if (m.type === "crossing") {
    const speed = m.speed_kmh == null ? "" : ", " + Math.round(m.speed_kmh) + " km/h";
    return ["crossing", "counted " + m.class + " #" + m.id + " over " + m.line + " (" + m.direction + ")" + speed];
  }
  return [m.state, m.state.replace("_", " ") + " " + m.transition + ": " + m.class + " #" + m.id + ", " + Math.round(m.speed_kmh) + " km/h"];
}

function addEvent(m) {
  const [kind, text] = eventText(m);
  const li = document.createElement("li");
  const t = document.createElement("span");
  t.className = "t"; t.textContent = m.time_s.toFixed(1) + " s";
  const body = document.createElement("span");
  body.className = kind; body.textContent = text;
  li.append(t, body);
  const list = $("events");
  list.prepend(li);
  while (list.children.length > MAX_EVENTS) list.lastChild.remove();
  $("events-count").textContent = String(Number($("events-count").textContent) + 1);
}

function row(cells, key, n) {
  const tr = document.createElement("tr");
  for (const c of cells) { const td = document.createElement("td"); td.textContent = c; tr.append(td); }
  const td = document.createElement("td"); td.className = "n"; td.textContent = n; tr.append(td);
  if (previousCounts.has(key) && previousCounts.get(key) !== n) tr.className = "changed";
  previousCounts.set(key, n);
  return tr;
}

function showCounts(c) {
  const head = $("counts-head"), body = $("counts");
  const rows = [];
  let total = 0;
  if (c.counting === "lines") {
    head.innerHTML = "<tr><th>line</th><th>direction</th><th>class</th><th>count</th></tr>";
    for (const r of c.lines) { rows.push(row([r.line, r.direction, r.class], r.line + r.direction + r.class, r.count)); total += r.count; }
    if (!c.lines.length) rows.push(row(["no crossings yet", "", ""], "none", 0));
  } else {
    head.innerHTML = "<tr><th>class</th><th>road users</th></tr>";
    for (const [k, n] of Object.entries(c.classes)) { rows.push(row([k], k, n)); total += n; }
  }
  body.replaceChildren(...rows);
  $("counts-total").textContent = total;
}

function showStatus(s) {
  $("fps").textContent = s.fps.toFixed(1);
  $("frames").textContent = s.frames;
  $("dropped").textContent = s.dropped_frames;
  $("reconnects").textContent = s.reconnects;
  $("device").textContent = s.device;
  $("detector-ms").textContent = s.detector_ms_per_frame.toFixed(1) + " ms";
  $("clients").textContent = s.clients.camera + s.clients.bev + s.clients.events;
  $("video").textContent = s.video;
  stalledPolls = s.frames === lastFrames ? stalledPolls + 1 : 0;
  lastFrames = s.frames;
  const dot = $("health-dot");
  if (s.state === "ended") { dot.className = "dot warn"; $("state").textContent = "ended: " + (s.ended || ""); }
  else if (stalledPolls >= 3) { dot.className = "dot bad"; $("state").textContent = "no frames"; }
  else if (s.reconnects > 0) { dot.className = "dot warn"; $("state").textContent = "running (reconnected)"; }
  else { dot.className = "dot ok"; $("state").textContent = "running"; }
}

async function poll() {
  try {
    showStatus(await getJson("/api/status"));
    showCounts(await getJson("/api/counts"));
  } catch (e) {
    $("health-dot").className = "dot bad";
    $("state").textContent = "server unreachable";
  }
}

async function start() {
  status = await getJson("/api/status");
  showStatus(status);
  const counts = await getJson("/api/counts");
  showCounts(counts);
  for (const m of counts.recent_events) addEvent(m);
  if (status.metres_per_pixel) {
    const img = new Image();
    img.onload = () => {
      background = img;
      $("map").width = img.naturalWidth; $("map").height = img.naturalHeight;
      drawMap();
    };
    img.src = "/api/map.png" + q;
  } else {
    $("map-note").hidden = false;
  }
  $("camera").src = "/stream.mjpg" + q;
  const events = new EventSource("/api/events" + q);
  events.addEventListener("frame", (e) => onFrame(JSON.parse(e.data)));
  events.addEventListener("event", (e) => addEvent(JSON.parse(e.data)));
  events.addEventListener("crossing", (e) => addEvent(JSON.parse(e.data)));
  setInterval(poll, 1000);
}

// The script is the last element of the body: the page is there to fill in.
start().catch((e) => { $("state").textContent = String(e); });
