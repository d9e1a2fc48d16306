// Pure geometry for the map: no DOM, no fetch. Everything here is in metres unless it says pixels.

// Chi-square quantile with 2 degrees of freedom at 95 %: the squared Mahalanobis radius of the
// 95 % confidence ellipse of a 2-D Gaussian.
export const CHI2_2DOF_95 = 5.991;

/**
 * The 95 % confidence ellipse of a 2x2 covariance [[sxx, sxy], [sxy, syy]] (m^2).
 * Returns {major, minor, angle}: semi-axes in metres (major >= minor) and the major axis's angle
 * in radians from +x towards +y. Null when cov is missing or not a finite symmetric PSD matrix.
 */
export function ellipse95(cov) {
  if (!Array.isArray(cov) || cov.length !== 2 || !Array.isArray(cov[0]) || !Array.isArray(cov[1])) {
    return null;
  }
  const entries = [cov[0][0], cov[0][1], cov[1][0], cov[1][1]];
  // Number(null) is 0: a missing entry must not pass for a certain coordinate.
  if (entries.some((v) => typeof v !== "number")) return null;
  const sxx = Number(cov[0][0]);
  const sxy = (Number(cov[0][1]) + Number(cov[1][0])) / 2;
  const syy = Number(cov[1][1]);
  if (![sxx, sxy, syy].every(Number.isFinite)) return null;
  // Eigenvalues of a symmetric 2x2 matrix: mean +- radius of its Mohr circle.
  const mean = (sxx + syy) / 2;
  const radius = Math.hypot((sxx - syy) / 2, sxy);
  const l1 = mean + radius;
  // Rounding can push a zero eigenvalue slightly negative; anything clearly negative is not a covariance.
  const tolerance = 1e-12 * Math.max(1, Math.abs(mean));
  const l2raw = mean - radius;
  if (l2raw < -tolerance) return null;
  const l2 = Math.max(0, l2raw);
  const angle = radius === 0 ? 0 : 0.5 * Math.atan2(2 * sxy, sxx - syy);
  return { major: Math.sqrt(CHI2_2DOF_95 * l1), minor: Math.sqrt(CHI2_2DOF_95 * l2), angle };
}

/** The axis-aligned half-extents (m) of an ellipse from ellipse95(), for fitting the view. */
export function ellipseExtent(e) {
  const c = Math.cos(e.angle);
  const s = Math.sin(e.angle);
  return {
    dx: Math.hypot(e.major * c, e.minor * s),
    dy: Math.hypot(e.major * s, e.minor * c),
  };
}

/**
 * A world-to-screen transform that fits the box {xmin, ymin, xmax, ymax} (m) into width x height
 * pixels with `margin` pixels on every side, the same scale on both axes, +y pointing up.
 * Returns {scale (px per m), x(m) -> px, y(m) -> px}.
 */
export function fitView(box, width, height, margin) {
  const spanX = Math.max(box.xmax - box.xmin, 1e-6);
  const spanY = Math.max(box.ymax - box.ymin, 1e-6);
  const usableW = Math.max(width - 2 * margin, 1);
  const usableH = Math.max(height - 2 * margin, 1);
  const scale = Math.min(usableW / spanX, usableH / spanY);
  const cx = (box.xmin + box.xmax) / 2;
  const cy = (box.ymin + box.ymax) / 2;
  return {
    scale,
    x: (mx) => width / 2 + (mx - cx) * scale,
    y: (my) => height / 2 - (my - cy) * scale,
  };
}

/**
 * The bounding box of points [{x, y, ext?: {dx, dy}}], padded so that a single point or a line of
 * points still gets an area of at least `minSpan` metres. Null when there are no finite points.
 */
export function boundingBox(points, minSpan = 2) {
  let xmin = Infinity;
  let ymin = Infinity;
  let xmax = -Infinity;
  let ymax = -Infinity;
  for (const p of points) {
    if (!Number.isFinite(p.x) || !Number.isFinite(p.y)) continue;
    const dx = p.ext ? p.ext.dx : 0;
    const dy = p.ext ? p.ext.dy : 0;
    xmin = Math.min(xmin, p.x - dx);
    xmax = Math.max(xmax, p.x + dx);
    ymin = Math.min(ymin, p.y - dy);
    ymax = Math.max(ymax, p.y + dy);
  }
  if (!Number.isFinite(xmin)) return null;
  const growX = Math.max(0, minSpan - (xmax - xmin)) / 2;
  const growY = Math.max(0, minSpan - (ymax - ymin)) / 2;
  return { xmin: xmin - growX, xmax: xmax + growX, ymin: ymin - growY, ymax: ymax + growY };
}

/**
 * The longest "round" length (1, 2 or 5 times a power of ten, metres) whose bar is at most
 * `maxPixels` long at `scale` px/m. Returns {metres, pixels, label}.
 */
export function scaleBar(scale, maxPixels) {
  const maxMetres = maxPixels / scale;
  let step = 10 ** Math.floor(Math.log10(maxMetres));
  for (const k of [5, 2, 1]) {
    if (k * step <= maxMetres) {
      step *= k;
      break;
    }
  }
  const label = step >= 1000 ? `${step / 1000} km` : step >= 1 ? `${step} m` : `${Math.round(step * 100)} cm`;
  return { metres: step, pixels: step * scale, label };
}

/**
 * Expresses true positions [{id, x, y}] in the paper's relative frame: sensor 1 at the origin,
 * sensor 2 on +x, sensor 3 at y > 0 (the convention of relative-frame estimates). Null when
 * sensor 1 or 2 is missing or they coincide; without sensor 3 no reflection is applied.
 */
export function toRelativeFrame(points) {
  const byId = new Map(points.map((p) => [Number(p.id), p]));
  const p1 = byId.get(1);
  const p2 = byId.get(2);
  if (!p1 || !p2) return null;
  const dx = p2.x - p1.x;
  const dy = p2.y - p1.y;
  const d = Math.hypot(dx, dy);
  if (d === 0) return null;
  const c = dx / d;
  const s = dy / d;
  // Rotate by -atan2(dy, dx) about sensor 1.
  const rotate = (p) => ({ id: p.id, x: c * (p.x - p1.x) + s * (p.y - p1.y), y: -s * (p.x - p1.x) + c * (p.y - p1.y) });
  let out = points.map(rotate);
  const p3 = out.find((p) => Number(p.id) === 3);
  if (p3 && p3.y < 0) out = out.map((p) => ({ id: p.id, x: p.x, y: -p.y }));
  return out;
}

/**
 * The RSSI the calibration predicts for a link tx -> rx at distance d metres: the paper's
 * s = a * log10(b * d) + c, with the receiving sensor's own a, b, c where given and the
 * transmitter's tx_offset_db added. Null when the calibration lacks a, b or c or d <= 0.
 */
export function predictedRssi(calibration, tx, rx, d) {
  if (!calibration || !(d > 0)) return null;
  const nodes = calibration.nodes || {};
  const own = nodes[String(rx)] || {};
  const a = Number(own.a ?? calibration.a);
  const b = Number(own.b ?? calibration.b);
  const c = Number(own.c ?? calibration.c);
  if (![a, b, c].every(Number.isFinite) || !(b > 0)) return null;
  const txOffset = Number((nodes[String(tx)] || {}).tx_offset_db ?? 0) || 0;
  return a * Math.log10(b * d) + c + txOffset;
}

/**
 * +1 when a larger reading means a stronger signal at sensor rx (dBm: a < 0), -1 when it means a
 * weaker one (the CC1000's raw ADC reading grows as the signal fades: a > 0); null without a.
 */
export function strengthSign(calibration, rx) {
  if (!calibration) return null;
  const own = (calibration.nodes || {})[String(rx)] || {};
  const a = Number(own.a ?? calibration.a);
  if (!Number.isFinite(a) || a === 0) return null;
  return a < 0 ? 1 : -1;
}

/**
 * `view` (from fitView) zoomed by `zoom` = {k, tx, ty}: screen = k * fitted + (tx, ty), in pixels.
 * {k: 1, tx: 0, ty: 0} is the fitted view itself.
 */
export function zoomView(view, zoom) {
  const { k, tx, ty } = zoom || { k: 1, tx: 0, ty: 0 };
  return { scale: view.scale * k, x: (mx) => k * view.x(mx) + tx, y: (my) => k * view.y(my) + ty };
}

/**
 * The zoom after scaling by `factor` about the screen point (px, py), which stays where it is;
 * k is kept within [minK, maxK].
 */
export function zoomAbout(zoom, factor, px, py, minK = 1, maxK = 64) {
  const k = Math.min(maxK, Math.max(minK, zoom.k * factor));
  const f = k / zoom.k;
  if (k === 1 && minK === 1) return { k: 1, tx: 0, ty: 0 }; // fully out: the fitted view again
  return { k, tx: px - f * (px - zoom.tx), ty: py - f * (py - zoom.ty) };
}

const overlaps = (a, b) => a.x < b.x + b.w && b.x < a.x + a.w && a.y < b.y + b.h && b.y < a.y + a.h;

/**
 * Where each sensor's label goes, in pixels, so that no two labels overlap and none covers a
 * sensor's marker: `items` = [{id, x, y, text}] (the marker's centre) in priority order (the
 * first are placed first); each label tries right-above, right-below, left-above, left-below
 * of its marker. Returns a Map id -> {x, y, anchor: "start" | "end"} for the labels that fit;
 * the others give way (their sensor still has its tooltip and the table row).
 */
export function placeLabels(items, { charPx = 8, heightPx = 13, markerPx = 7, gapPx = 10 } = {}) {
  const markers = items.map((it) => ({ x: it.x - markerPx, y: it.y - markerPx, w: 2 * markerPx, h: 2 * markerPx, id: it.id }));
  // A uniform grid over the boxes keeps this near-linear for a thousand sensors.
  const cell = 48;
  const grid = new Map();
  const keyOf = (i, j) => `${i},${j}`;
  const cellsOf = (b) => {
    const out = [];
    for (let i = Math.floor(b.x / cell); i <= Math.floor((b.x + b.w) / cell); i += 1) {
      for (let j = Math.floor(b.y / cell); j <= Math.floor((b.y + b.h) / cell); j += 1) out.push(keyOf(i, j));
    }
    return out;
  };
  const add = (b) => {
    for (const key of cellsOf(b)) {
      const list = grid.get(key);
      if (list) list.push(b);
      else grid.set(key, [b]);
    }
  };
  const free = (b, own) => {
    for (const key of cellsOf(b)) {
      for (const other of grid.get(key) || []) if (other.id !== own && overlaps(b, other)) return false;
    }
    return true;
  };
  for (const m of markers) add(m);
  const placed = new Map();
  for (const it of items) {
    const w = charPx * String(it.text).length;
    // Boxes beside the marker: above right (where labels always were), below right, above
    // left, below left; each just clear of the marker.
    const candidates = [
      { x: it.x + gapPx - 2, y: it.y - markerPx - heightPx + 3, anchor: "start" },
      { x: it.x + gapPx - 2, y: it.y + markerPx - 3, anchor: "start" },
      { x: it.x - gapPx + 2 - w, y: it.y - markerPx - heightPx + 3, anchor: "end" },
      { x: it.x - gapPx + 2 - w, y: it.y + markerPx - 3, anchor: "end" },
    ];
    for (const c of candidates) {
      const box = { x: c.x, y: c.y, w, h: heightPx, id: `label-${it.id}` };
      if (free(box, it.id)) {
        add(box);
        // The text's own anchor point: its baseline, at the box's left or right edge.
        // The text's anchor point: its baseline (about a fifth of the box above its bottom), at
        // the box's left edge ("start") or right edge ("end").
        placed.set(it.id, { x: c.anchor === "start" ? c.x - it.x : c.x + w - it.x, y: c.y + 0.78 * heightPx - it.y, anchor: c.anchor });
        break;
      }
    }
  }
  return placed;
}
