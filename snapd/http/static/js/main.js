// The page's composition root: holds the state, loads it from the API, follows the events, wires
// the controls, and schedules redraws.
import { ApiError, getJson, getToken, listOf, postJson, setToken } from "./api.js";
import { LinkAccumulator } from "./links.js";
import { connectLive } from "./live.js";
import { drawMap, linkLegend } from "./map.js";
import { zoomAbout } from "./geometry.js";
import { drawAnchors, drawCalibration, drawFrame, drawOffMap, drawRound, drawStatus } from "./panel.js";
import { drawTable, toCsv, sortRows } from "./table.js";
import { mapModel, tableRows } from "./view.js";

const $ = (id) => document.getElementById(id);
const MEASUREMENT_PAGE = 2000;
const LINK_REFRESH_MS = 2000; // while a round streams, links are re-read at most this often

const state = {
  positions: null, // GET /api/v1/positions or the latest `positions` event
  nodes: new Map(), // id -> node (GET /api/v1/nodes, `node` events)
  round: null, // the newest round
  calibration: null,
  anchors: [],
  truth: null, // the simulator's true positions, when it exposes them
  links: null, // LinkAccumulator of the positions' round
  daemonUp: null,
  linkUp: null,
  linkReason: "",
  streamUp: null,
  lastContact: null,
  busy: false, // a start or stop request is in flight
  sort: { key: "id", dir: 1 },
  zoom: { k: 1, tx: 0, ty: 0 }, // the user's zoom and pan over the fitted map (pixels)
  pendingAction: null, // the action to retry once a token is entered
};

// "auto": every link of a small network; above AUTO_THIN_ABOVE sensors, each sensor's best 3
// (a hundred sensors hear each other over thousands of links, which would hide the sensors).
const AUTO_THIN_ABOVE = 12;
function linksPerSensor(choice, sensors) {
  if (choice === "auto") return sensors > AUTO_THIN_ABOVE ? 3 : 0;
  return Number(choice) || 0;
}

let frameRequested = false;
function redraw() {
  if (frameRequested) return;
  frameRequested = true;
  requestAnimationFrame(() => {
    frameRequested = false;
    const options = {
      links: document.querySelector('input[name="links"]:checked').value,
      ellipses: $("show-ellipses").checked,
      truth: $("show-truth").checked && Boolean(state.truth),
      zoom: state.zoom,
    };
    const model = mapModel(state);
    options.linksPerSensor = linksPerSensor($("links-per").value, model.sensors.length);
    $("map-empty").hidden = drawMap($("map"), model, options);
    const legend = linkLegend(options.links, model.unit);
    const item = $("legend-links");
    item.hidden = legend === null;
    if (legend) {
      const swatch = document.createElement("span");
      swatch.className = "swatch";
      swatch.style.background = legend.gradient;
      const svg = $("map");
      const drawn = Number(svg.dataset.linksDrawn || 0);
      const total = Number(svg.dataset.linksTotal || 0);
      const note = drawn < total ? `; ${drawn} of ${total} links shown (each sensor's ${options.linksPerSensor} ${options.links === "residual" ? "largest residuals" : "strongest"})` : "";
      item.replaceChildren(swatch, ` ${legend.text}${note}`);
    }
    $("zoom-state").textContent = state.zoom.k > 1 ? `zoom ${state.zoom.k.toFixed(1)}x` : "";
    $("zoom-out").disabled = state.zoom.k <= 1;
    $("zoom-fit").disabled = state.zoom.k <= 1;
    $("legend-truth").hidden = !options.truth;
    // The ghosts' legend says why there are two places, with the frame's probability.
    const ghost = model.sensors.find((s) => s.mirror);
    $("legend-mirror").hidden = !ghost;
    if (ghost) $("legend-mirror-text").textContent = `mirror place: the mirror image of the layout fits the readings nearly as well: p = ${ghost.mirror.p.toFixed(2)}`;
    const rows = tableRows(state);
    const active = model.sensors.find((s) => s.active);
    drawTable($("table"), rows, state.sort, active ? active.id : null, (key) => {
      state.sort = { key, dir: state.sort.key === key ? -state.sort.dir : 1 };
      redraw();
    });
    drawOffMap(rows);
    drawFrame(state.positions, state.anchors);
    drawRound(state);
    drawStatus(state);
    drawCalibration(state.calibration);
    drawAnchors(state.anchors);
    document.body.dataset.ready = "true"; // tests wait for the first full draw
  });
}

function setPositions(positions) {
  state.positions = positions;
  const round = positions && positions.round;
  if (round !== undefined && round !== null && (!state.links || state.links.round !== round)) {
    state.links = new LinkAccumulator(round);
  }
  scheduleLinks(positions && positions.stage === "final");
  loadTruth();
  redraw();
}

// --- links: the raw samples of the positions' round, read incrementally with the API's cursor.
let linksTimer = null;
let linksRunning = false;
function scheduleLinks(now) {
  if (linksTimer !== null && !now) return;
  clearTimeout(linksTimer);
  linksTimer = setTimeout(readLinks, now ? 0 : LINK_REFRESH_MS);
}

async function readLinks() {
  linksTimer = null;
  const acc = state.links;
  if (!acc || linksRunning) return;
  linksRunning = true;
  try {
    for (let pages = 0; pages < 100 && acc === state.links; pages += 1) {
      const after = acc.cursor === null ? "" : `&after=${encodeURIComponent(acc.cursor)}`;
      const page = await getJson(`measurements?round=${encodeURIComponent(acc.round)}&limit=${MEASUREMENT_PAGE}${after}`);
      if (!page || acc !== state.links) break;
      acc.add(page.samples || []);
      if (page.next === null || page.next === undefined) break;
      acc.cursor = page.next;
    }
  } catch (error) {
    console.warn(`snapd: could not read the round's measurements: ${error.message}`);
  } finally {
    linksRunning = false;
  }
  redraw();
}

// --- loading everything (at start, when the event stream opens without resuming, and on `reset`).
// The rounds come newest first, paged: the first page of one is the newest round.
function newestRound(body) {
  const rounds = listOf(body, "rounds");
  return rounds.reduce((best, r) => (!best || r.id > best.id ? r : best), null);
}

async function loadAll() {
  const [positions, nodes, rounds, calibration, anchors] = await Promise.allSettled([
    getJson("positions"), getJson("nodes"), getJson("rounds?limit=1"), getJson("calibration"), getJson("anchors"),
  ]);
  if (nodes.status === "fulfilled") state.nodes = new Map(listOf(nodes.value, "nodes").map((n) => [Number(n.id), n]));
  if (rounds.status === "fulfilled") state.round = newestRound(rounds.value);
  if (calibration.status === "fulfilled" && calibration.value) {
    state.calibration = calibration.value.calibration || calibration.value;
  }
  if (anchors.status === "fulfilled") state.anchors = listOf(anchors.value, "anchors");
  if (positions.status === "fulfilled") setPositions(positions.value);
  else redraw();
}

// The true positions exist only when the daemon runs the embedded simulator (serial sim://...);
// asking a real network's daemon for them would only log a 404. Simulated sensors may move, so
// the truth is re-read with new positions, at most every TRUTH_REFRESH_MS.
const TRUTH_REFRESH_MS = 2000;
let simulated = false;
let truthReadAt = -Infinity;
function noteSerial(health) {
  simulated = String(health.serial || "").startsWith("sim:");
  if (simulated && state.truth === null) loadTruth();
}

let truthTimer = null;
async function loadTruth() {
  if (!simulated || truthTimer !== null) return;
  const wait = truthReadAt + TRUTH_REFRESH_MS - performance.now();
  if (wait > 0) {
    // Too soon after the last read: read once more when the interval is over, so the last
    // positions of a burst still get their truth.
    truthTimer = setTimeout(() => {
      truthTimer = null;
      loadTruth();
    }, wait);
    return;
  }
  truthReadAt = performance.now();
  try {
    const truth = await getJson("sim/truth");
    if (truth === null) simulated = false; // 404: this daemon has no truth to give after all
    state.truth = truth ? listOf(truth, "nodes").map((t) => ({ id: Number(t.id), x: Number(t.x), y: Number(t.y) })) : null;
  } catch {
    state.truth = null;
  }
  $("truth-toggle").hidden = !state.truth;
  redraw();
}

// --- events
function onEvent(type, data) {
  state.lastContact = new Date();
  if (type === "positions") {
    setPositions(data);
  } else if (type === "round") {
    // Rounds only move forward: an event about an older round (a late one) must not replace the newest.
    const current = state.round;
    if (!current || data.id >= current.id) state.round = current && current.id === data.id ? { ...current, ...data } : data;
    if (data.state === "complete" && state.links) scheduleLinks(true);
    redraw();
  } else if (type === "node") {
    const id = Number(data.id);
    state.nodes.set(id, { ...(state.nodes.get(id) || {}), ...data });
    redraw();
  } else if (type === "link") {
    state.linkUp = data.state === "up";
    state.linkReason = data.reason || "";
    redraw();
  } else if (type === "reset") {
    // The daemon cannot replay what this page missed (it restarted, or the page was away too
    // long): read everything again. The stream goes on from the reset.
    loadAll();
  }
}

// --- controls
async function act(action) {
  state.busy = true;
  $("round-error").textContent = "";
  redraw();
  try {
    await action();
    state.pendingAction = null;
    $("token-box").hidden = !getToken();
  } catch (error) {
    if (error instanceof ApiError && error.status === 401) {
      state.pendingAction = action;
      $("token-box").hidden = false;
      $("round-error").textContent = getToken()
        ? "The daemon refused the API token: enter the right one."
        : "This daemon needs an API token to change anything: enter it below.";
      $("token").focus();
    } else {
      $("round-error").textContent = error.message || String(error);
    }
  } finally {
    state.busy = false;
    redraw();
  }
}

async function startRound(event) {
  event.preventDefault();
  const polls = Number($("polls").value);
  if (!Number.isInteger(polls) || polls < 1) {
    $("round-error").textContent = "Polls per sensor must be a whole number of at least 1.";
    $("polls").focus();
    return;
  }
  await act(async () => {
    const body = { polls };
    if ($("continuous").checked) body.continuous = true;
    const round = await postJson("rounds", body);
    if (round && round.id !== undefined) {
      state.round = { ...round };
      const fresh = await getJson(`rounds/${round.id}`);
      if (fresh && state.round.id === fresh.id) state.round = { ...state.round, ...fresh };
    }
  });
}

async function stopRound() {
  const round = state.round;
  if (!round) return;
  await act(async () => {
    await postJson(`rounds/${round.id}/stop`, {});
    const fresh = await getJson(`rounds/${round.id}`);
    if (fresh && state.round && state.round.id === fresh.id) state.round = fresh;
  });
}

function useToken() {
  setToken($("token").value.trim());
  const retry = state.pendingAction;
  if (retry) act(retry);
}

async function copyCsv() {
  const csv = toCsv(sortRows(tableRows(state), state.sort));
  let copied = false;
  try {
    await navigator.clipboard.writeText(csv);
    copied = true;
  } catch {
    // The clipboard API needs a secure context (localhost is one; a LAN address over http is not):
    // fall back to selecting the text in a hidden textarea.
    const area = document.createElement("textarea");
    area.value = csv;
    area.setAttribute("readonly", "");
    area.style.position = "fixed";
    area.style.opacity = "0";
    document.body.appendChild(area);
    area.select();
    copied = document.execCommand("copy");
    area.remove();
  }
  $("copy-state").textContent = copied ? "Copied." : "Could not copy: use Download CSV.";
}

function downloadCsv() {
  const csv = toCsv(sortRows(tableRows(state), state.sort));
  $("download-csv").href = `data:text/csv;charset=utf-8,${encodeURIComponent(csv)}`;
}

// How often health is polled: 3 s, or `?health_ms=N` in the page's URL (200 ms to 60 s), for a
// screen on a slow link that should poll less, or a test that should notice faster.
function healthInterval() {
  const asked = Number(new URLSearchParams(location.search).get("health_ms"));
  return Number.isFinite(asked) && asked > 0 ? Math.min(60000, Math.max(200, asked)) : 3000;
}

// --- zoom and pan: the wheel (about the pointer), dragging, and the +, − and Fit buttons.
function wireZoom(svg) {
  const centre = () => [svg.clientWidth / 2, svg.clientHeight / 2];
  const zoomBy = (factor, px, py) => {
    state.zoom = zoomAbout(state.zoom, factor, px, py);
    redraw();
  };
  $("zoom-in").addEventListener("click", () => zoomBy(1.5, ...centre()));
  $("zoom-out").addEventListener("click", () => zoomBy(1 / 1.5, ...centre()));
  $("zoom-fit").addEventListener("click", () => {
    state.zoom = { k: 1, tx: 0, ty: 0 };
    redraw();
  });
  svg.addEventListener("wheel", (e) => {
    e.preventDefault();
    const box = svg.getBoundingClientRect();
    zoomBy(Math.exp(-e.deltaY * 0.002), e.clientX - box.left, e.clientY - box.top);
  }, { passive: false });
  let drag = null;
  svg.addEventListener("pointerdown", (e) => {
    if (e.button !== 0 || state.zoom.k <= 1) return;
    drag = { x: e.clientX, y: e.clientY, tx: state.zoom.tx, ty: state.zoom.ty };
    svg.setPointerCapture(e.pointerId);
    svg.classList.add("panning");
  });
  svg.addEventListener("pointermove", (e) => {
    if (!drag) return;
    state.zoom = { ...state.zoom, tx: drag.tx + e.clientX - drag.x, ty: drag.ty + e.clientY - drag.y };
    redraw();
  });
  const end = () => {
    drag = null;
    svg.classList.remove("panning");
  };
  svg.addEventListener("pointerup", end);
  svg.addEventListener("pointercancel", end);
  // The keyboard: + and - zoom, the arrows pan, 0 fits, while the map or a sensor has the focus.
  svg.addEventListener("keydown", (e) => {
    const step = 40;
    const pans = { ArrowLeft: [step, 0], ArrowRight: [-step, 0], ArrowUp: [0, step], ArrowDown: [0, -step] };
    if (e.key === "+" || e.key === "=") zoomBy(1.5, ...centre());
    else if (e.key === "-") zoomBy(1 / 1.5, ...centre());
    else if (e.key === "0") {
      state.zoom = { k: 1, tx: 0, ty: 0 };
      redraw();
    } else if (pans[e.key] && state.zoom.k > 1) {
      state.zoom = { ...state.zoom, tx: state.zoom.tx + pans[e.key][0], ty: state.zoom.ty + pans[e.key][1] };
      redraw();
    } else return;
    e.preventDefault();
  });
}

function wire() {
  $("round-form").addEventListener("submit", startRound);
  $("stop").addEventListener("click", stopRound);
  $("token-save").addEventListener("click", useToken);
  $("token").addEventListener("keydown", (e) => {
    if (e.key === "Enter") useToken();
  });
  $("token").value = getToken();
  $("token-box").hidden = !getToken();
  $("copy-csv").addEventListener("click", copyCsv);
  // The link's href is filled as it is activated, so it always holds the current rows.
  $("download-csv").addEventListener("click", downloadCsv);
  for (const input of document.querySelectorAll('input[name="links"], #show-ellipses, #show-truth')) {
    input.addEventListener("change", redraw);
  }
  $("links-per").addEventListener("change", redraw);
  wireZoom($("map"));
  new ResizeObserver(redraw).observe($("map"));
  connectLive({
    healthIntervalMs: healthInterval(),
    onEvent,
    onStream: (open, resumed) => {
      state.streamUp = open;
      if (open) {
        state.lastContact = new Date();
        // A resumed stream replays what was missed, or says `reset`: no reload needed here.
        if (!resumed) loadAll();
      }
      redraw();
    },
    onHealth: (health) => {
      state.daemonUp = health !== null;
      if (health) {
        state.lastContact = new Date();
        if (health.link !== undefined) state.linkUp = health.link === "up";
        noteSerial(health);
        if (health.link === "up") state.linkReason = "";
        else if (health.link_reason) state.linkReason = health.link_reason;
      }
      redraw();
    },
  });
  loadAll();
}

wire();
