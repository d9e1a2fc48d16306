// From the daemon's answers (held in main.js's state) to what the map and the table show. Pure.
import { ellipse95, strengthSign, toRelativeFrame } from "./geometry.js";
import { linksFor } from "./links.js";

// Node states (GET /api/v1/nodes) that mean "it did not answer": the daemon marks a sensor that
// never completed its turn "failed"; the others are spellings a future daemon may use.
const SILENT_STATES = new Set(["failed", "silent", "lost", "dead", "missing", "unreachable", "offline"]);

/** "silent" | "outlier" | "unloc" | "ok": the one status a sensor is drawn with (worst first). */
export function statusOf(position, node) {
  const flags = (position && position.flags) || [];
  if ((node && SILENT_STATES.has(String(node.state))) || flags.includes("silent")) return "silent";
  if (flags.includes("outlier")) return "outlier";
  if (position && position.localizable === false) return "unloc";
  return "ok";
}

/** The id of the sensor active in `round`, or null when no round runs. */
export function activeSensor(round) {
  if (!round || (round.state !== "running" && round.state !== "pending")) return null;
  const progress = round.progress || {};
  const id = progress.active ?? progress.active_node ?? round.active ?? null;
  return id === null || id === undefined ? null : Number(id);
}

/** A round's progress as a fraction in [0, 1], or null when its progress does not say. */
export function progressFraction(round) {
  const p = (round && round.progress) || {};
  if (Number.isFinite(p.fraction)) return Math.min(1, Math.max(0, p.fraction));
  const pairs = [["nodes_done", "nodes_total"], ["done", "total"], ["polls_done", "polls_total"], ["sensors_done", "sensors_total"], ["completed", "total"]];
  for (const [done, total] of pairs) {
    if (Number.isFinite(p[done]) && Number.isFinite(p[total]) && p[total] > 0) return Math.min(1, p[done] / p[total]);
  }
  return null;
}

/** Each flag with why it was raised ("biased: transmits +6.1 dB ..."), one per line; "" without flags. */
export function flagReasons(position) {
  const flags = (position && Array.isArray(position.flags) && position.flags) || [];
  const reasons = (position && position.flag_reasons) || {};
  return flags.map((f) => (reasons[f] ? `${f}: ${reasons[f]}` : String(f))).join("\n");
}

/** A sensor's offsets in words (transmit and receive apart when known), "" when none were estimated. */
function offsetText(position) {
  const o = position.offsets;
  if (!o || !Number.isFinite(o.total_db)) return "";
  const std = (v) => (Number.isFinite(v) ? ` ± ${v.toFixed(1)}` : "");
  const parts = [`total ${o.total_db.toFixed(1)}${std(o.total_std_db)} dB`];
  if (Number.isFinite(o.tx_db)) parts.push(`transmit ${o.tx_db.toFixed(1)}${std(o.tx_std_db)} dB`);
  if (Number.isFinite(o.rx_db)) parts.push(`receive ${o.rx_db.toFixed(1)}${std(o.rx_std_db)} dB`);
  return parts.join(", ");
}

/**
 * A sensor's second place when the frame's reflection is uncertain ({x, y, p, ellipse}), or null.
 * The whole layout may be the mirror image across the x axis: then the sensor is there, with
 * probability p.
 */
export function mirrorOf(position) {
  const m = position && position.mirror;
  if (!m || !Number.isFinite(m.x) || !Number.isFinite(m.y) || !Number.isFinite(m.p)) return null;
  return { x: m.x, y: m.y, p: m.p, ellipse: ellipse95(m.cov) };
}

/** Why a sensor has a second place, with both places' probabilities, in words. */
export function mirrorText(mirror) {
  const pct = (v) => `${(100 * v).toFixed(v < 0.1 || v > 0.9 ? 1 : 0)} %`;
  return `the mirror image of the layout fits the readings nearly as well: p = ${mirror.p.toFixed(2)} that the sensor is at (${mirror.x.toFixed(2)}, ${mirror.y.toFixed(2)}) m (${pct(mirror.p)}) rather than at its estimate (${pct(1 - mirror.p)}); its 95 % region is both ellipses together`;
}

/** The view model drawMap() takes, from the state main.js keeps. */
export function mapModel(state) {
  const positions = (state.positions && state.positions.nodes) || [];
  const anchorIds = new Set(state.anchors.map((a) => Number(a.id)));
  const active = activeSensor(state.round);
  const sensors = positions
    .filter((p) => Number.isFinite(p.x) && Number.isFinite(p.y))
    .map((p) => ({
      id: Number(p.id),
      x: p.x,
      y: p.y,
      ellipse: ellipse95(p.cov),
      status: statusOf(p, state.nodes.get(Number(p.id))),
      flags: Array.isArray(p.flags) ? p.flags.map(String) : [],
      reasons: flagReasons(p),
      crb: Number.isFinite(p.crb_m) ? p.crb_m : null,
      mirror: mirrorOf(p),
      anchor: anchorIds.has(Number(p.id)),
      active: Number(p.id) === active,
    }));
  const frame = (state.positions && state.positions.frame) || "relative";
  let truth = state.truth;
  // The simulator's truth is in the scenario's own (absolute) coordinates; relative estimates
  // follow the paper's convention, so the truth is brought into it before it is drawn.
  if (truth && frame === "relative") truth = toRelativeFrame(truth);
  const byId = new Map(sensors.map((s) => [s.id, s]));
  const calibration = state.calibration;
  return {
    sensors,
    anchors: state.anchors,
    truth,
    links: state.links ? linksFor(state.links, byId, calibration) : [],
    frame,
    unit: (calibration && calibration.unit) || "dBm",
    sigma: Number(calibration && calibration.sigma_db) > 0 ? Number(calibration.sigma_db) : 4,
    sign: strengthSign(calibration, null) ?? 1,
  };
}

// One clock on the whole page: UTC, to the second, and said so ("UTC"), as the API's times are.

/** An ISO 8601 time as "YYYY-MM-DD HH:MM:SS UTC" (the table's dates). */
export function utcSeconds(iso) {
  const t = new Date(iso);
  return Number.isNaN(t.getTime()) ? String(iso) : `${t.toISOString().slice(0, 19).replace("T", " ")} UTC`;
}

/** A moment (a Date) as "HH:MM:SS UTC" (the status lines: today's times). */
export function clockTime(date) {
  return Number.isNaN(date.getTime()) ? "—" : `${date.toISOString().slice(11, 19)} UTC`;
}

/** The table's rows: every positioned sensor, then every known node without a position. */
export function tableRows(state) {
  const model = mapModel(state);
  const positions = new Map(((state.positions && state.positions.nodes) || []).map((p) => [Number(p.id), p]));
  const ids = new Set([...positions.keys(), ...state.nodes.keys()]);
  const anchorIds = new Set(state.anchors.map((a) => Number(a.id)));
  const drawn = new Map(model.sensors.map((s) => [s.id, s]));
  const names = { ok: "localized", unloc: "not localizable", outlier: "outlier", silent: "silent" };
  return [...ids].map((id) => {
    const p = positions.get(id);
    const node = state.nodes.get(id);
    const s = drawn.get(id);
    return {
      id,
      x: p ? p.x : null,
      y: p ? p.y : null,
      major: s && s.ellipse ? s.ellipse.major : null,
      minor: s && s.ellipse ? s.ellipse.minor : null,
      status: p ? names[statusOf(p, node)] : node && SILENT_STATES.has(String(node.state)) ? "silent" : "no position",
      flags: p && p.flags ? p.flags.join(" ") : "",
      anchor: anchorIds.has(id) ? "yes" : "",
      state: node && node.state !== undefined ? `${node.state}${node.relay ? " (relay)" : ""}${node.warning ? `: ${node.warning}` : ""}` : "",
      last_seen: node && node.last_seen ? utcSeconds(node.last_seen) : "",
      battery: node && Number.isFinite(node.battery_mv ?? node.battery) ? Number(node.battery_mv ?? node.battery) : null,
      crb: p && Number.isFinite(p.crb_m) ? p.crb_m : null,
      offset: p && Number.isFinite(p.offset_db) ? p.offset_db : null,
      residual: p && Number.isFinite(p.residual_rms) ? p.residual_rms : null,
      mirror: s && s.mirror ? `(${s.mirror.x.toFixed(2)}, ${s.mirror.y.toFixed(2)}), p = ${s.mirror.p.toFixed(2)}` : "",
      why: { flags: p ? flagReasons(p) : "", offset: p ? offsetText(p) : "", mirror: s && s.mirror ? mirrorText(s.mirror) : "" },
    };
  });
}
