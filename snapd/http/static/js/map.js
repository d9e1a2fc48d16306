// Draws the map into an <svg> from a view model built by main.js. Redraws everything each time:
// a network has tens of sensors, so a full redraw costs well under a millisecond and keeps no
// state that could drift from the data.
import { boundingBox, ellipseExtent, fitView, placeLabels, scaleBar, zoomView } from "./geometry.js";
import { bestPerSensor } from "./links.js";
import { mirrorText } from "./view.js";

const SVG_NS = "http://www.w3.org/2000/svg";
const MARGIN_PX = 36;

function el(name, attrs, parent) {
  const node = document.createElementNS(SVG_NS, name);
  for (const [k, v] of Object.entries(attrs || {})) node.setAttribute(k, String(v));
  if (parent) parent.appendChild(node);
  return node;
}

function title(parent, text) {
  const t = el("title", {}, parent);
  t.textContent = text;
}

const fmt = (v, digits = 2) => (Number.isFinite(v) ? v.toFixed(digits) : "—");
const STATUS_TEXT = { ok: "localized", unloc: "not localizable", outlier: "outlier", silent: "silent" };

// Above this many links, each is no longer its own element with a tooltip: links of the same
// (quantized) style are drawn as one path, which keeps a redraw of a dense network fast
// (docs/benchmarks.md has the figures).
const LINK_DETAIL_MAX = 300;
const LINK_LEVELS = 8;
// Above this many sensors the ellipses are drawn as outlines only (page.css: .ellipses.dense).
const DENSE_ABOVE = 12;

// Rounds t in [0, 1] to one of `levels` steps (no rounding when levels is 0).
const quantize = (t, levels) => (levels ? Math.round(t * (levels - 1)) / (levels - 1) : t);

/** Stroke colour and width of a link in the chosen mode (in `levels` steps if > 0), or null to leave it out. */
function linkStyle(link, mode, range, sigma, levels) {
  if (mode === "rssi") {
    if (!Number.isFinite(link.rssi)) return null;
    // Strongest link of the set: thick and dark; weakest: thin and pale. `range` is of the
    // strengths (reading times the unit's sign), so that this holds for ADC readings too.
    const strength = range.sign * link.rssi;
    const t = quantize(range.max > range.min ? (strength - range.min) / (range.max - range.min) : 1, levels);
    return { color: `rgba(40, 60, 90, ${(0.25 + 0.6 * t).toFixed(2)})`, width: 1 + 4 * t };
  }
  if (mode === "residual") {
    if (!Number.isFinite(link.stronger)) return null;
    // In units of the calibration's shadowing spread: |r| = 3 sigma is the widest stroke.
    const z = quantize(Math.min(Math.abs(link.stronger) / sigma, 3) / 3, levels);
    const color = link.stronger >= 0 ? `rgba(201, 42, 42, ${(0.3 + 0.6 * z).toFixed(2)})` : `rgba(25, 113, 194, ${(0.3 + 0.6 * z).toFixed(2)})`;
    return { color, width: 1 + 5 * z };
  }
  return null;
}

// The size of a label's characters, measured once on a probe label (the font is the page's).
let metrics = null;
function labelMetrics(svg) {
  if (metrics) return metrics;
  const probe = el("text", { class: "label", x: -1000, y: -1000 }, svg);
  probe.textContent = "0000000000";
  const box = probe.getBBox();
  probe.remove();
  if (!(box.width > 0)) return { charPx: 9, heightPx: 16 }; // not laid out (hidden): a safe guess
  metrics = { charPx: box.width / 10, heightPx: box.height };
  return metrics;
}

/** How a link ranks among its sensor's links in the chosen mode (higher is drawn first). */
function linkScore(mode, sign) {
  if (mode === "residual") return (l) => (Number.isFinite(l.stronger) ? Math.abs(l.stronger) : NaN);
  return (l) => sign * l.rssi;
}

/**
 * Draws the links into `group`: one element each with a tooltip, or bucketed paths when many;
 * with `perSensor` > 0 only each sensor's strongest (or, by residual, most surprising) few.
 * Returns {drawn, total}.
 */
function drawLinks(group, model, mode, view, byId, perSensor) {
  let min = Infinity;
  let max = -Infinity;
  for (const l of model.links) {
    const strength = model.sign * l.rssi;
    if (Number.isFinite(strength)) {
      min = Math.min(min, strength);
      max = Math.max(max, strength);
    }
  }
  const range = { min, max, sign: model.sign };
  const shown = mode === "none" ? [] : bestPerSensor(model.links, perSensor, linkScore(mode, model.sign));
  const detailed = shown.length <= LINK_DETAIL_MAX;
  const buckets = new Map(); // "color|width" -> path data, when not detailed
  for (const link of shown) {
    const style = linkStyle(link, mode, range, model.sigma, detailed ? 0 : LINK_LEVELS);
    const a = byId.get(link.a);
    const b = byId.get(link.b);
    if (!style || !a || !b) continue;
    const x1 = view.x(a.x).toFixed(1);
    const y1 = view.y(a.y).toFixed(1);
    const x2 = view.x(b.x).toFixed(1);
    const y2 = view.y(b.y).toFixed(1);
    const width = style.width.toFixed(1);
    if (!detailed) {
      const key = `${style.color}|${width}`;
      const parts = buckets.get(key) || [];
      parts.push(`M${x1},${y1}L${x2},${y2}`);
      buckets.set(key, parts);
      continue;
    }
    const line = el("line", {
      class: "link", x1, y1, x2, y2, stroke: style.color, "stroke-width": width, "data-link": `${link.a}-${link.b}`,
    }, group);
    const residual = Number.isFinite(link.residual)
      ? `, residual ${link.residual >= 0 ? "+" : ""}${fmt(link.residual, 1)} ${unitName(model.unit)} (${link.stronger >= 0 ? "stronger" : "weaker"} than the model at the estimated distance)`
      : "";
    title(line, `link ${link.a}–${link.b}: mean RSSI ${fmt(link.rssi, 1)} ${unitName(model.unit)}${residual} (${link.n} samples)`);
  }
  for (const [key, parts] of buckets) {
    const [color, width] = key.split("|");
    el("path", { class: "link-bucket", d: parts.join(""), stroke: color, "stroke-width": width, fill: "none" }, group);
  }
  return { drawn: shown.length, total: model.links.length };
}

/**
 * Redraws `svg` for `model`:
 * {sensors: [{id, x, y, ellipse, status, flags, anchor, active}], anchors: [{id, x, y}] (known positions,
 *  drawn in the absolute frame only), truth: [{id, x, y}] or null, links: [{a, b, rssi, residual, n}],
 *  frame, unit, sigma, sign (+1: a larger reading is a stronger signal, -1: a weaker one)}; `options` = {links: "none" | "rssi" | "residual", ellipses, truth}.
 * Returns false when there was nothing to draw.
 */
export function drawMap(svg, model, options) {
  const width = svg.clientWidth || 600;
  const height = svg.clientHeight || 400;
  svg.setAttribute("viewBox", `0 0 ${width} ${height}`);
  // The redraw replaces the sensors' elements: a keyboard user's focus must survive it.
  const focused = document.activeElement && document.activeElement.closest ? document.activeElement.closest("#map g.sensor") : null;
  const focusedId = focused ? focused.dataset.id : null;
  for (const child of [...svg.children]) if (child.tagName !== "desc") child.remove();

  const points = model.sensors.map((s) => ({ x: s.x, y: s.y }));
  // A sensor's second place (the frame's reflection uncertain) is in the view too.
  for (const s of model.sensors) if (s.mirror) points.push({ x: s.mirror.x, y: s.mirror.y });
  const showAnchors = model.frame === "absolute";
  if (showAnchors) points.push(...model.anchors);
  if (options.truth && model.truth) points.push(...model.truth);
  const core = boundingBox(points);
  if (!core) return false;
  // Ellipses widen the view, but by at most half the network's span: a sensor the data do not
  // fix gets a covariance of hundreds of metres, and fitting that would shrink the network to a dot
  // (its ellipse is still drawn, clipped at the map's edge).
  const cap = Math.max(core.xmax - core.xmin, core.ymax - core.ymin) / 2;
  if (options.ellipses) {
    for (const s of model.sensors) {
      if (!s.ellipse) continue;
      const ext = ellipseExtent(s.ellipse);
      points.push({ x: s.x, y: s.y, ext: { dx: Math.min(ext.dx, cap), dy: Math.min(ext.dy, cap) } });
      if (s.mirror && s.mirror.ellipse) {
        const m = ellipseExtent(s.mirror.ellipse);
        points.push({ x: s.mirror.x, y: s.mirror.y, ext: { dx: Math.min(m.dx, cap), dy: Math.min(m.dy, cap) } });
      }
    }
  }
  const box = boundingBox(points);
  // The fitted view, then the user's zoom and pan on top of it (in pixels).
  const view = zoomView(fitView(box, width, height, MARGIN_PX), options.zoom);
  const z = options.zoom || { k: 1, tx: 0, ty: 0 };
  svg.dataset.zoom = `${z.k} ${z.tx} ${z.ty}`; // for the tests: the zoom factor and the pan (px)
  const byId = new Map(model.sensors.map((s) => [s.id, s]));

  // Axes through the origin: in the relative frame they are the frame's definition (sensor 1 at
  // the origin, sensor 2 on +x).
  const axes = el("g", { class: "axes", "aria-hidden": "true" }, svg);
  if (box.ymin <= 0 && box.ymax >= 0) el("line", { class: "axis", x1: 0, x2: width, y1: view.y(0), y2: view.y(0) }, axes);
  if (box.xmin <= 0 && box.xmax >= 0) el("line", { class: "axis", y1: 0, y2: height, x1: view.x(0), x2: view.x(0) }, axes);

  const linkCount = drawLinks(el("g", { class: "links" }, svg), model, options.links, view, byId, options.linksPerSensor || 0);
  svg.dataset.linksDrawn = String(linkCount.drawn);
  svg.dataset.linksTotal = String(linkCount.total);

  if (options.ellipses) {
    const dense = model.sensors.length > DENSE_ABOVE;
    const ells = el("g", { class: dense ? "ellipses dense" : "ellipses", "aria-hidden": "true" }, svg);
    for (const s of model.sensors) {
      if (!s.ellipse || s.ellipse.major * view.scale < 0.5) continue;
      const cx = view.x(s.x);
      const cy = view.y(s.y);
      // Screen y points down, so a counter-clockwise world angle is a negative SVG rotation.
      el("ellipse", {
        class: `ell ${s.status}`, cx, cy, rx: s.ellipse.major * view.scale, ry: s.ellipse.minor * view.scale,
        transform: `rotate(${(-s.ellipse.angle * 180) / Math.PI} ${cx} ${cy})`, "data-id": s.id,
      }, ells);
    }
  }

  // Ghosts: each sensor's second place when the whole layout may be its mirror image (faded, with
  // its own ellipse and a line to the estimate it mirrors). Drawn under the sensors.
  const mirrored = model.sensors.filter((s) => s.mirror);
  svg.dataset.ghosts = String(mirrored.length);
  if (mirrored.length) {
    const ghosts = el("g", { class: "ghosts" }, svg);
    for (const s of mirrored) {
      const m = s.mirror;
      const cx = view.x(m.x);
      const cy = view.y(m.y);
      el("line", { class: "ghost-line", x1: view.x(s.x), y1: view.y(s.y), x2: cx, y2: cy, "data-id": s.id }, ghosts);
      if (options.ellipses && m.ellipse && m.ellipse.major * view.scale >= 0.5) {
        el("ellipse", {
          class: "ell ghost", cx, cy, rx: m.ellipse.major * view.scale, ry: m.ellipse.minor * view.scale,
          transform: `rotate(${(-m.ellipse.angle * 180) / Math.PI} ${cx} ${cy})`, "data-id": s.id,
        }, ghosts);
      }
      const label = `sensor ${s.id}, mirror place: x ${fmt(m.x)} m, y ${fmt(m.y)} m, p = ${fmt(m.p)}`;
      const g = el("g", {
        class: "ghost", transform: `translate(${cx.toFixed(1)} ${cy.toFixed(1)})`, "data-id": s.id,
        "data-x": m.x, "data-y": m.y, "data-p": m.p, role: "img", "aria-label": label,
      }, ghosts);
      title(g, `${label}\n${mirrorText(m)}`);
      el("circle", { class: "mk ghost", r: 6 }, g);
      const text = el("text", { class: "label ghost-label", x: 8, y: -8 }, g);
      text.textContent = `${s.id}′`;
    }
  }

  if (showAnchors) {
    const known = el("g", { class: "anchors-known" }, svg);
    for (const a of model.anchors) {
      const g = el("g", { transform: `translate(${view.x(a.x)} ${view.y(a.y)})` }, known);
      el("path", { class: "anchor-known", d: "M-7,0 L7,0 M0,-7 L0,7" }, g);
      title(g, `anchor ${a.id}: known position (${fmt(a.x)}, ${fmt(a.y)}) m`);
    }
  }

  if (options.truth && model.truth) {
    const truth = el("g", { class: "truths" }, svg);
    for (const t of model.truth) {
      const s = byId.get(Number(t.id));
      if (s) el("line", { class: "truth-line", x1: view.x(s.x), y1: view.y(s.y), x2: view.x(t.x), y2: view.y(t.y) }, truth);
      const g = el("g", { class: "truth-mark", transform: `translate(${view.x(t.x)} ${view.y(t.y)})`, "data-id": t.id }, truth);
      el("path", { class: "truth", d: "M-5,-5 L5,5 M-5,5 L5,-5" }, g);
      const id = el("text", { class: "truth-label", x: 7, y: 12 }, g);
      id.textContent = String(t.id);
      const error = s ? `, estimate off by ${fmt(Math.hypot(s.x - t.x, s.y - t.y))} m` : "";
      title(g, `sensor ${t.id}: true position (${fmt(t.x)}, ${fmt(t.y)}) m${error}`);
    }
  }

  // Labels give way: placed in priority order (the active sensor, then the ones in trouble,
  // anchors, then by id) wherever they cover no other label and no marker; the rest are left out.
  const rank = (s) => (s.active ? 0 : s.status !== "ok" ? 1 : s.anchor ? 2 : 3);
  const order = [...model.sensors].sort((p, q) => rank(p) - rank(q) || p.id - q.id);
  const labels = placeLabels(order.map((s) => ({ id: s.id, x: view.x(s.x), y: view.y(s.y), text: String(s.id) })), labelMetrics(svg));
  svg.dataset.labelsShown = String(labels.size);
  const sensors = el("g", { class: "sensors" }, svg);
  for (const s of model.sensors) {
    const classes = ["sensor", s.status];
    if (s.active) classes.push("active");
    const flags = s.flags.length ? ` (${s.flags.join(", ").replace(/_/g, " ")})` : "";
    const label = `sensor ${s.id}, ${STATUS_TEXT[s.status]}${flags}${s.anchor ? ", anchor" : ""}${s.active ? ", active" : ""}: x ${fmt(s.x)} m, y ${fmt(s.y)} m` + (s.ellipse ? `, 95 % ellipse ${fmt(s.ellipse.major)} by ${fmt(s.ellipse.minor)} m` : "");
    const g = el("g", {
      class: classes.join(" "), transform: `translate(${view.x(s.x).toFixed(1)} ${view.y(s.y).toFixed(1)})`,
      "data-id": s.id, "data-x": s.x, "data-y": s.y, tabindex: 0, role: "img", "aria-label": label,
    }, sensors);
    const bound = s.crb !== null ? `\nCramér-Rao bound ${fmt(s.crb)} m` : "";
    const second = s.mirror ? `\nor at its mirror place (${fmt(s.mirror.x)}, ${fmt(s.mirror.y)}) m: ${mirrorText(s.mirror)}` : "";
    title(g, `${label}${bound}${s.reasons ? `\n${s.reasons}` : ""}${second}`);
    el("circle", { class: "focus-ring", r: 15 }, g);
    if (s.active) el("circle", { class: "active-ring", r: 11 }, g);
    if (s.status === "outlier") el("path", { class: "mk outlier", d: "M0,-8 L8,0 L0,8 L-8,0 Z" }, g);
    else el("circle", { class: `mk ${s.status}`, r: 6 }, g);
    if (s.anchor) el("rect", { class: "mk anchor", x: -9, y: -9, width: 18, height: 18 }, g);
    const at = labels.get(s.id);
    if (at) {
      const text = el("text", { class: "label", x: at.x.toFixed(1), y: at.y.toFixed(1), "text-anchor": at.anchor }, g);
      text.textContent = String(s.id);
    }
  }

  if (focusedId !== null) {
    const again = sensors.querySelector(`g.sensor[data-id="${CSS.escape(focusedId)}"]`);
    if (again) again.focus({ preventScroll: true });
  }

  // Scale bar, bottom left, at most a quarter of the width.
  const bar = scaleBar(view.scale, Math.max(40, width / 4));
  const sb = el("g", { class: "scalebar", transform: `translate(${MARGIN_PX / 2} ${height - 14})`, "aria-label": `scale bar ${bar.label}` }, svg);
  el("line", { x1: 0, y1: 0, x2: bar.pixels, y2: 0 }, sb);
  el("line", { x1: 0, y1: -5, x2: 0, y2: 5 }, sb);
  el("line", { x1: bar.pixels, y1: -5, x2: bar.pixels, y2: 5 }, sb);
  const label = el("text", { x: bar.pixels + 6, y: 4, id: "scale-label" }, sb);
  label.textContent = bar.label;
  return true;
}

/** The legend's entry for the link mode: {gradient (CSS), text}, or null when links are hidden. */
export function linkLegend(mode, unit) {
  if (mode === "rssi") {
    return { gradient: "linear-gradient(90deg, rgba(40,60,90,.25), rgba(40,60,90,.85))", text: `link: weak → strong mean RSSI (${unitName(unit)})` };
  }
  if (mode === "residual") {
    return {
      gradient: "linear-gradient(90deg, rgba(25,113,194,.9), rgba(25,113,194,.3), rgba(201,42,42,.3), rgba(201,42,42,.9))",
      text: "link residual: weaker ← model → stronger than predicted (widest at 3σ)",
    };
  }
  return null;
}

/** The unit of RSSI readings as a person reads it. */
export function unitName(unit) {
  const u = String(unit || "dbm").toLowerCase();
  return u === "adc" ? "ADC counts" : u === "dbm" ? "dBm" : String(unit);
}
