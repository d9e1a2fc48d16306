// The side panel and the status line: connection state, round, calibration, anchors.
import { unitName } from "./map.js";
import { activeSensor, clockTime, progressFraction } from "./view.js";

const $ = (id) => document.getElementById(id);
const time = (d) => (d ? clockTime(d) : "never");

/** The daemon and relay-link pills, and the banner that says what is down (null state: not known yet). */
export function drawStatus(state) {
  const daemon = $("daemon-state");
  const link = $("link-state");
  const reachable = state.daemonUp === true;
  daemon.dataset.state = state.daemonUp === null ? "unknown" : reachable ? "up" : "down";
  daemon.textContent = state.daemonUp === null ? "daemon: connecting…" : reachable ? "daemon: reachable" : "daemon: unreachable";
  if (!reachable) {
    link.dataset.state = "unknown";
    link.textContent = "relay link: unknown";
  } else {
    link.dataset.state = state.linkUp === null ? "unknown" : state.linkUp ? "up" : "down";
    link.textContent = state.linkUp === null ? "relay link: unknown" : state.linkUp ? "relay link: up" : "relay link: down";
  }
  const banner = $("banner");
  let message = "";
  if (state.daemonUp === false) {
    message = `The daemon is unreachable (last answer ${time(state.lastContact)}). Retrying; the map shows the last data received.`;
  } else if (reachable && state.linkUp === false) {
    message = `The link to the relay is down${state.linkReason ? ` (${state.linkReason})` : ""}: no sensor data until it is back.`;
  } else if (reachable && state.streamUp === false) {
    message = "Live updates are interrupted; reconnecting.";
  }
  banner.hidden = message === "";
  banner.dataset.kind = state.daemonUp === false ? "daemon" : state.linkUp === false ? "link" : message ? "stream" : "";
  banner.textContent = message;
}

function describeProgress(progress) {
  const parts = [];
  for (const [k, v] of Object.entries(progress || {})) {
    if (typeof v === "number" || typeof v === "string") parts.push(`${k.replace(/_/g, " ")}: ${v}`);
  }
  return parts.join(" · ");
}

/** The round section: state, progress bar, and which buttons make sense now. */
export function drawRound(state) {
  const round = state.round;
  const running = Boolean(round && (round.state === "running" || round.state === "pending"));
  $("start").disabled = running || state.busy || state.daemonUp === false;
  $("stop").disabled = !running || state.busy;
  const bar = $("round-progress");
  if (!round) {
    $("round-state").textContent = "No round yet.";
    bar.hidden = true;
    $("round-detail").textContent = "";
    return;
  }
  const active = activeSensor(round);
  let text = `Round ${round.id}: ${round.state}`;
  if (active !== null) text += `, sensor ${active} active`;
  if (round.reason) text += ` (${round.reason})`;
  $("round-state").textContent = text;
  const fraction = progressFraction(round);
  bar.hidden = !running && fraction === null;
  if (fraction === null) bar.removeAttribute("value");
  else bar.value = round.state === "complete" ? 1 : fraction;
  bar.setAttribute("aria-valuetext", fraction === null ? "in progress" : `${Math.round(100 * bar.value)} %`);
  $("round-detail").textContent = describeProgress(round.progress);
}

function definitionList(entries) {
  const dl = document.createElement("dl");
  for (const [k, v] of entries) {
    const dt = document.createElement("dt");
    dt.textContent = k;
    const dd = document.createElement("dd");
    dd.textContent = v;
    dl.append(dt, dd);
  }
  return dl;
}

/** The calibration in use: the model's parameters, then any per-sensor overrides. */
export function drawCalibration(calibration) {
  const box = $("calibration");
  if (!calibration) {
    box.textContent = "not available";
    return;
  }
  // Every value in its unit: a, c and the spread are in the readings' unit (dB for dBm readings).
  const unit = unitName(calibration.unit);
  const spread = String(calibration.unit).toLowerCase() === "adc" ? unit : "dB";
  const entries = [["model", "s = a·log10(b·d) + c, d in m"]];
  const shown = { unit, a: `${calibration.a} ${spread} per decade`, b: `${calibration.b} per m`, c: `${calibration.c} ${unit}`, sigma: `${calibration.sigma_db} ${spread}` };
  for (const [key, value] of Object.entries(shown)) {
    const raw = key === "sigma" ? calibration.sigma_db : key === "unit" ? calibration.unit : calibration[key];
    if (raw !== undefined && raw !== null) entries.push([key, value]);
  }
  if (calibration.source) entries.push(["source", String(calibration.source)]);
  for (const [id, own] of Object.entries(calibration.nodes || {})) {
    // The API lists every key of a per-sensor entry; only those that differ from the network's matter.
    const set = Object.entries(own).filter(([k, v]) => v !== null && !(k === "tx_offset_db" && Number(v) === 0));
    if (set.length) entries.push([`sensor ${id}`, set.map(([k, v]) => `${k} ${v}`).join(", ")]);
  }
  box.replaceChildren(definitionList(entries));
}

/** The anchors in use, or a sentence saying the frame is relative because there are none. */
export function drawAnchors(anchors) {
  const box = $("anchors");
  if (!anchors.length) {
    box.textContent = "None: positions are in the relative frame.";
    return;
  }
  box.replaceChildren(definitionList(anchors.map((a) => [`sensor ${a.id}`, `(${Number(a.x).toFixed(2)}, ${Number(a.y).toFixed(2)}) m`])));
}

/** Known sensors that have no position: silent or discovered but not yet measured. */
export function drawOffMap(rows) {
  const list = $("off-map");
  const off = rows.filter((r) => r.x === null);
  list.replaceChildren(
    ...(off.length ? off : [null]).map((r) => {
      const li = document.createElement("li");
      li.textContent = r ? `sensor ${r.id}: ${r.status}${r.state && r.state !== r.status ? ` (node state ${r.state})` : ""}` : "none";
      return li;
    }),
  );
}

/** The frame's name and what it means, and the estimate's stage. */
export function drawFrame(positions, anchors) {
  const frame = $("frame-name");
  const stage = $("stage");
  if (!positions) {
    frame.textContent = "frame: —";
    stage.textContent = "";
    $("scale-note").hidden = true;
    return;
  }
  frame.replaceChildren("frame: ");
  const name = document.createElement("strong");
  name.textContent = positions.frame || "relative";
  frame.append(name, positions.frame === "absolute"
    ? ` (fitted to ${anchors.length} anchor${anchors.length === 1 ? "" : "s"})`
    : " (sensor 1 at the origin, sensor 2 on +x, sensor 3 above)");
  if (Number.isFinite(positions.reflection_p) && positions.frame !== "absolute") {
    frame.append(` · mirror image: ${(100 * positions.reflection_p).toFixed(positions.reflection_p < 0.1 ? 1 : 0)} % likely`);
    frame.title = "the probability that the whole layout is the mirror image of the truth (the relative frame fixes the reflection by sensor 3's side)";
  } else {
    frame.removeAttribute("title");
  }
  const scale = $("scale-note");
  scale.hidden = positions.scale_known !== false;
  const bits = [];
  if (positions.stage === "none") bits.push("no estimate yet");
  else if (positions.stage) bits.push(`estimate: ${positions.stage}`);
  if (positions.round !== undefined && positions.round !== null) bits.push(`round ${positions.round}`);
  if (positions.updated_at) bits.push(`updated ${clockTime(new Date(positions.updated_at))}`);
  const cal = positions.calibration;
  if (cal && cal.source) bits.push(`calibration: ${cal.source}${cal.name ? ` (${cal.name})` : ""}`);
  stage.textContent = bits.join(" · ");
}
