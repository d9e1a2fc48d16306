// Radio links between sensors, aggregated from a round's raw samples (GET /api/v1/measurements).
// No DOM here: the map draws what linksFor() returns.
import { predictedRssi, strengthSign } from "./geometry.js";

/** Running mean RSSI per directed link (tx -> rx) of one round, fed page by page. */
export class LinkAccumulator {
  constructor(round) {
    this.round = round;
    this.cursor = null; // the API's `next`: where the following page starts
    this.done = false; // true once a page answered next = null (more may come while streaming)
    this.directed = new Map(); // "tx>rx" -> {tx, rx, sum, n, kind}
  }

  /** Adds one page of samples [{tx, rx, rssi, kind}]; ignores samples without a finite RSSI. */
  add(samples) {
    for (const s of samples) {
      // Number(null) is 0, a plausible reading: a missing one must be caught before converting.
      if (s.rssi === null || s.rssi === undefined || s.rssi === "") continue;
      const rssi = Number(s.rssi);
      if (!Number.isFinite(rssi)) continue;
      const key = `${s.tx}>${s.rx}`;
      let link = this.directed.get(key);
      if (!link) {
        link = { tx: Number(s.tx), rx: Number(s.rx), sum: 0, n: 0, kind: s.kind || "dbm" };
        this.directed.set(key, link);
      }
      link.sum += rssi;
      link.n += 1;
    }
  }
}

/**
 * The undirected links between positioned sensors: [{a, b, rssi, residual, stronger, n}], a < b.
 * `rssi` is the mean over both directions' means; `residual` is measured minus the calibration's
 * prediction at the estimated distance, averaged over both directions, or null where the
 * calibration or a position is missing or the samples' unit differs from the calibration's;
 * `stronger` is the same residual signed so that > 0 means a stronger signal than predicted
 * (in ADC units a stronger signal is a smaller reading).
 */
export function linksFor(accumulator, positionsById, calibration) {
  const pairs = new Map();
  for (const link of accumulator.directed.values()) {
    if (link.tx === link.rx || link.n === 0) continue;
    const a = Math.min(link.tx, link.rx);
    const b = Math.max(link.tx, link.rx);
    const key = `${a}-${b}`;
    let pair = pairs.get(key);
    if (!pair) {
      pair = { a, b, means: [], residuals: [], stronger: [], n: 0 };
      pairs.set(key, pair);
    }
    const mean = link.sum / link.n;
    pair.means.push(mean);
    pair.n += link.n;
    const pa = positionsById.get(link.tx);
    const pb = positionsById.get(link.rx);
    const unit = (calibration && calibration.unit) || "dbm";
    if (pa && pb && link.kind === unit) {
      const predicted = predictedRssi(calibration, link.tx, link.rx, Math.hypot(pa.x - pb.x, pa.y - pb.y));
      const sign = strengthSign(calibration, link.rx);
      if (predicted !== null && sign !== null) {
        pair.residuals.push(mean - predicted);
        pair.stronger.push(sign * (mean - predicted));
      }
    }
  }
  const average = (xs) => (xs.length ? xs.reduce((s, x) => s + x, 0) / xs.length : null);
  return [...pairs.values()]
    .filter((p) => positionsById.has(p.a) && positionsById.has(p.b))
    .map((p) => ({
      a: p.a, b: p.b, rssi: average(p.means), residual: average(p.residuals), stronger: average(p.stronger), n: p.n,
    }));
}

/**
 * The links worth drawing when there are many: each sensor's `perSensor` best by `score` (higher
 * is better; links without a finite score are left out), kept when either end chose it. All of
 * them when `perSensor` is 0.
 */
export function bestPerSensor(links, perSensor, score) {
  const scored = links.map((l) => ({ l, s: score(l) })).filter((x) => Number.isFinite(x.s));
  if (!perSensor) return scored.map((x) => x.l);
  const bySensor = new Map();
  for (const x of scored) {
    for (const id of [x.l.a, x.l.b]) {
      const list = bySensor.get(id);
      if (list) list.push(x);
      else bySensor.set(id, [x]);
    }
  }
  const kept = new Set();
  for (const list of bySensor.values()) {
    list.sort((p, q) => q.s - p.s);
    for (const x of list.slice(0, perSensor)) kept.add(x.l);
  }
  return links.filter((l) => kept.has(l));
}
