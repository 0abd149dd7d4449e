// The alert inbox (open and acknowledged alerts of your subjects) and the per-subject counts
// the subject list shows as badges. Acting on an alert is one POST; the inbox then reloads.
import { api, listAll } from "./api.js";
import { announce, el, fromTemplate, slot } from "./dom.js";
import { plural } from "./format.js";

const UNRESOLVED = "/v1/alerts?state=open&state=acknowledged";
const RULE_TEXT = {
  no_weigh_in: "no weigh-in", no_intake_log: "no intake log", off_reference: "off the reference",
  saturated: "saturated", safety_limit: "safety limit binding", held_measurement: "DXA held",
  fluid_shift: "suspected fluid shift", wrong_person: "suspected wrong person",
  low_adherence: "low adherence",
};

/** The unresolved alerts' count per subject id. */
export async function unresolvedCounts() {
  const counts = new Map();
  for (const alert of await listAll(UNRESOLVED)) {
    counts.set(alert.subject_id, (counts.get(alert.subject_id) ?? 0) + 1);
  }
  return counts;
}

export function alertBadge(count) {
  return el("span", { className: "badge badge-warn", "data-alerts": String(count) }, plural(count, "alert"));
}

function evidenceText(evidence) {
  return Object.entries(evidence)
    .filter(([, v]) => v !== null && typeof v !== "object")
    .map(([k, v]) => `${k.replaceAll("_", " ")}: ${v}`)
    .join(", ");
}

function actionButton(alert, verb, main) {
  const button = el("button", { type: "button", className: "link-button", "data-action": verb }, verb);
  button.addEventListener("click", async () => {
    button.disabled = true;
    try {
      await api(`/v1/alerts/${alert.id}/${verb}`, { method: "POST" });
      announce(`Alert ${verb === "resolve" ? "resolved" : "acknowledged"}.`);
      await showAlerts(main);
    } catch (error) {
      slot(main, "error").textContent = error.message;
      button.disabled = false;
    }
  });
  return button;
}

export async function showAlerts(main) {
  main.replaceChildren(fromTemplate("tpl-alerts"));
  const tbody = main.querySelector("#alert-table tbody");
  const [alerts, subjects] = await Promise.all([listAll(UNRESOLVED), listAll("/v1/subjects")]);
  const names = new Map(subjects.map((s) => [s.id, s.external_id ?? `subject ${s.id.slice(0, 8)}`]));
  slot(main, "count").textContent = plural(alerts.length, "unresolved alert");
  if (!alerts.length) {
    tbody.append(el("tr", {}, el("td", { colSpan: 6 }, "Nothing to act on.")));
    return;
  }
  for (const alert of alerts) {
    const actions = el("td", { "data-label": "Act" });
    if (alert.state === "open") actions.append(actionButton(alert, "acknowledge", main), " ");
    actions.append(actionButton(alert, "resolve", main));
    tbody.append(el("tr", { "data-alert": alert.id, "data-rule": alert.rule, "data-state": alert.state },
      el("th", { scope: "row" }, el("a", { href: `#/subjects/${alert.subject_id}` }, names.get(alert.subject_id) ?? alert.subject_id)),
      el("td", { "data-label": "Alert" }, RULE_TEXT[alert.rule] ?? alert.rule),
      el("td", { "data-label": "Since" }, alert.started_on, el("span", { className: "sub" }, ` last seen ${alert.last_seen_on}`)),
      el("td", { "data-label": "Evidence" }, evidenceText(alert.evidence)),
      el("td", { "data-label": "State" }, alert.state),
      actions));
  }
}
