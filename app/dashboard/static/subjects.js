// The subject list: one row per subject, filled in as each subject's summary arrives.
import { alertBadge, unresolvedCounts } from "./alerts.js";
import { HISTORY_PAGE, api, eachLimited, listAll } from "./api.js";
import { el, fromTemplate, slot, statusBadge } from "./dom.js";
import { addDays, dxaText, num, plural, signed, todayIso } from "./format.js";
import { OUTPUT_LABEL, summarize } from "./plan.js";
import { massUnit } from "./units.js";

const RECENT_DAYS = 60;

async function loadSummary(subject, today) {
  const base = `/v1/subjects/${subject.id}`;
  const from = [addDays(today, -RECENT_DAYS), subject.baseline.date].sort()[1];
  const [recommendation, recent, measurements] = await Promise.all([
    api(`${base}/recommendation`),
    listAll(`${base}/days?from=${from}`, HISTORY_PAGE),
    listAll(`${base}/measurements`, HISTORY_PAGE),
  ]);
  // nothing logged lately: read the whole history to find the last log
  const days = recent.length ? recent : await listAll(`${base}/days`, HISTORY_PAGE);
  return summarize({ subject, recommendation, days, measurements, today });
}

function fillRow(row, summary) {
  const [attention, weight, distance, dxa, status] = row.querySelectorAll("td");
  attention.replaceChildren(
    ...(summary.attention.length
      ? summary.attention.map((r) => el("span", { className: "badge badge-warn", "data-reason": r.key }, r.text))
      : [el("span", { className: "sub" }, "nothing")]),
  );
  const latest = summary.latestWeight;
  const unit = massUnit(summary.units);
  weight.replaceChildren(
    latest !== null ? `${num(latest, 1)} ${unit}` : "no weigh-in",
    latest !== null ? el("span", { className: "sub" }, ` on ${summary.latestWeightDate}`) : "",
  );
  distance.replaceChildren(
    summary.distance === null ? "—" : `${signed(summary.distance, 2)} ${unit}`,
    el("span", { className: "sub" }, ` ${OUTPUT_LABEL[summary.output]}`),
  );
  dxa.textContent = dxaText(summary.lastDxaDate, summary.daysSinceDxa);
  dxa.dataset.days = summary.daysSinceDxa === null ? "" : String(summary.daysSinceDxa);
  status.replaceChildren();
  if (summary.status) status.append(statusBadge(summary.status));
  if (summary.missingDays > 0) {
    status.append(
      " ",
      el("span", { className: "badge badge-warn", "data-missing": String(summary.missingDays) },
        `missing logs for ${plural(summary.missingDays, "day")}`),
    );
  }
  row.dataset.loaded = "true";
  row.dataset.attention = String(summary.attention.length);
  row.dataset.missing = String(summary.missingDays);
}

/** Most reasons first, then the longest without a log, then by name: a clinic day's order. */
function sortRows(tbody) {
  const key = (row) => [Number(row.dataset.attention ?? -1), Number(row.dataset.missing ?? 0)];
  const rows = [...tbody.rows].sort((a, b) => {
    const [ra, ma] = key(a);
    const [rb, mb] = key(b);
    return rb - ra || mb - ma || a.dataset.name.localeCompare(b.dataset.name);
  });
  tbody.append(...rows);
}

export async function showSubjects(main) {
  main.replaceChildren(fromTemplate("tpl-list"));
  const tbody = main.querySelector("#subject-table tbody");
  const [subjects, alertCounts] = await Promise.all([listAll("/v1/subjects"), unresolvedCounts()]);
  slot(main, "count").textContent = plural(subjects.length, "subject");
  if (!subjects.length) {
    tbody.append(el("tr", {}, el("td", { colSpan: 6 }, "No subjects yet: create one with POST /v1/subjects (see the API docs at /docs).")));
    return;
  }
  const rows = subjects.map((subject) => {
    const name = subject.external_id ?? `subject ${subject.id.slice(0, 8)}`;
    const link = el("a", { href: `#/subjects/${subject.id}` }, name);
    const alerts = alertCounts.get(subject.id);
    const badge = alerts ? [" ", alertBadge(alerts)] : [];
    const labels = ["Needs attention", "Latest weight", "Distance to plan", "Latest DXA", "Status"];
    const cells = labels.map((label) => el("td", { "data-label": label }, "…"));
    const row = el("tr", { "data-subject": subject.id, "data-name": name }, el("th", { scope: "row" }, link, ...badge), ...cells);
    tbody.append(row);
    return row;
  });
  const today = todayIso();
  await eachLimited(subjects, 4, async (subject, index) => {
    try {
      fillRow(rows[index], await loadSummary(subject, today));
    } catch (error) {
      const cells = rows[index].querySelectorAll("td");
      cells.forEach((cell) => { cell.textContent = ""; });
      cells[4].textContent = `unavailable: ${error.message}`;
      rows[index].dataset.loaded = "error";
    }
  });
  sortRows(tbody);
  tbody.dataset.sorted = "true";
}
