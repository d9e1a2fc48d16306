// The table view: the map's data as sortable rows, and the same rows as CSV.

/**
 * Columns: key, header, kind ("num" sorts numerically and right-aligns, "text" otherwise), digits,
 * and what the column means (the header's tooltip). New columns go last: the CSV keeps its order.
 */
export const COLUMNS = [
  { key: "id", header: "id", kind: "num", digits: 0, help: "the sensor's id" },
  { key: "x", header: "x (m)", kind: "num", digits: 3, help: "estimated x, in the frame named above the map" },
  { key: "y", header: "y (m)", kind: "num", digits: 3, help: "estimated y, in the frame named above the map" },
  { key: "major", header: "95 % major (m)", kind: "num", digits: 3, help: "semi-major axis of the 95 % confidence ellipse" },
  { key: "minor", header: "95 % minor (m)", kind: "num", digits: 3, help: "semi-minor axis of the 95 % confidence ellipse" },
  { key: "status", header: "status", kind: "text", help: "how the sensor is drawn: localized, not localizable, outlier or silent" },
  { key: "flags", header: "flags", kind: "text", help: "what the estimator noticed; hover a cell for why" },
  { key: "anchor", header: "anchor", kind: "text", help: "a sensor whose position is known (it fixes the absolute frame)" },
  { key: "state", header: "node state", kind: "text", help: "what the sensor last announced" },
  { key: "last_seen", header: "last seen", kind: "text", help: "when the daemon last heard from it (UTC)" },
  { key: "battery", header: "battery (mV)", kind: "num", digits: 0, help: "its supply voltage as last announced" },
  { key: "crb", header: "bound (m)", kind: "num", digits: 3, help: "Cramér-Rao bound: the smallest RMS position error any unbiased estimate can reach from these links" },
  { key: "offset", header: "offset (dB)", kind: "num", digits: 1, help: "estimated radio offset, transmit + receive: how much hotter than the calibration its links read" },
  { key: "residual", header: "residual RMS", kind: "num", digits: 2, help: "RMS of its links' residuals in units of the calibration's sigma (about 1 when the model fits)" },
  { key: "mirror", header: "mirror place (m)", kind: "text", help: "where the sensor is if the whole layout is the mirror image across the x axis, and how likely that is (p): the data leave the reflection open, so it is at one of two places" },
];

function cellText(row, column) {
  const v = row[column.key];
  if (v === null || v === undefined || v === "") return "";
  if (column.kind === "num") return Number.isFinite(v) ? v.toFixed(column.digits) : String(v);
  return String(v);
}

const isMissing = (v) => v === null || v === undefined || v === "";

function compareValues(va, vb, column) {
  if (column.kind === "num") return Number(va) - Number(vb);
  return String(va).localeCompare(String(vb));
}

/** Sorts a copy of `rows` by `sort` = {key, dir: 1 | -1}; empty cells go last either way; ties keep id order. */
export function sortRows(rows, sort) {
  const column = COLUMNS.find((c) => c.key === sort.key) || COLUMNS[0];
  return [...rows].sort((a, b) => {
    const ma = isMissing(a[column.key]);
    const mb = isMissing(b[column.key]);
    let c = ma || mb ? Number(ma) - Number(mb) : sort.dir * compareValues(a[column.key], b[column.key], column);
    if (c === 0) c = a.id - b.id;
    return c;
  });
}

/** The rows as RFC 4180 CSV (header line first, CRLF line ends), with the same formatting as the table. */
export function toCsv(rows) {
  const quote = (s) => (/[",\r\n]/.test(s) ? `"${s.replace(/"/g, '""')}"` : s);
  const lines = [COLUMNS.map((c) => quote(c.key)).join(",")];
  for (const row of rows) lines.push(COLUMNS.map((c) => quote(cellText(row, c))).join(","));
  return lines.join("\r\n") + "\r\n";
}

/**
 * Fills `table` (with an empty <thead><tr>) with `rows` sorted by `sort`; a click on a header
 * calls onSort(key). Headers are buttons, so they sort from the keyboard too.
 */
export function drawTable(table, rows, sort, activeId, onSort) {
  const head = table.tHead.rows[0];
  if (head.cells.length === 0) {
    for (const column of COLUMNS) {
      const th = document.createElement("th");
      th.scope = "col";
      th.className = column.kind === "text" ? "text" : "";
      th.dataset.key = column.key;
      const button = document.createElement("button");
      button.type = "button";
      button.textContent = column.header;
      button.title = column.help;
      button.addEventListener("click", () => onSort(column.key));
      th.appendChild(button);
      head.appendChild(th);
    }
  }
  for (const th of head.cells) {
    th.setAttribute("aria-sort", th.dataset.key === sort.key ? (sort.dir > 0 ? "ascending" : "descending") : "none");
  }
  const body = table.tBodies[0];
  body.replaceChildren();
  for (const row of sortRows(rows, sort)) {
    const tr = document.createElement("tr");
    tr.dataset.id = String(row.id);
    if (row.id === activeId) tr.className = "row-active";
    for (const column of COLUMNS) {
      const td = document.createElement(column.key === "id" ? "th" : "td");
      if (column.key === "id") td.scope = "row";
      if (column.kind === "text") td.className = "text";
      td.textContent = cellText(row, column);
      const why = row.why && row.why[column.key];
      if (why) td.title = why;
      tr.appendChild(td);
    }
    body.appendChild(tr);
  }
}
