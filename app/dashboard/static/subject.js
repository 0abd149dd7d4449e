// One subject: cards, four charts, the day and DXA forms; the what-if panel is whatif.js.
import { HISTORY_PAGE, api, idempotencyKey, listAll } from "./api.js";
import { band, COLORS, dots, draw, line, renderTable } from "./charts.js";
import { announce, el, fillDefinitions, fromTemplate, slot, statusBadge } from "./dom.js";
import { addDays, dayNumber, dxaText, isoDateError, num, plural, todayIso } from "./format.js";
import { busy, clearErrors, readFields, setFieldError, showProblem } from "./forms.js";
import { OUTPUT_LABEL, STALE_LOG_DAYS, counted, latestDxa, missingLogs, planReference } from "./plan.js";
import { energyUnit, fig, massUnit, named, units, useUnits } from "./units.js";
import { setupWhatIf } from "./whatif.js";

const BOUND_TEXT = {
  ei_min: ["energy intake", "lower", "energy_intake_kcal", "min", 0, "energy"],
  ei_max: ["energy intake", "upper", "energy_intake_kcal", "max", 0, "energy"],
  delta_min: ["activity δ", "lower", "activity_delta", "min", 2, ""],
  delta_max: ["activity δ", "upper", "activity_delta", "max", 2, ""],
};
// limits that hold whatever the plan asks (decision 0022): the advice was held back by one
const SAFETY_TEXT = {
  clinical_floor: "the clinical intake floor raised the intake",
  max_weekly_loss: "the cap on weekly loss slowed the plan",
  max_lean_fraction_of_loss: "the plan's lean-share goal held the loss",
};

// where a baseline figure came from (baseline.sources; decision 0022): the equations by name
const EQUATION_TEXT = {
  "jackson-2002-bmi-age": "Jackson et al. 2002, from age and BMI",
  "mifflin-st-jeor-1990-x-pal": "Mifflin–St Jeor 1990 resting rate × activity level",
  "ecf-25/70-of-fat-free-mass": "25/70 of the fat-free mass",
  "weight-minus-fat-and-ecf": "weight minus fat and ECF",
  "weight-minus-fat-and-lean": "weight minus fat and lean",
  "silva-ecf": "Silva et al., from sex, age, height and weight",
};
const BASELINE_FIGURES = [
  ["fat_mass_kg", "Fat mass", "base-fat", 1, "mass"],
  ["lean_mass_kg", "Lean mass", "base-lean", 1, "mass"],
  ["ecf_kg", "Extracellular fluid", "base-ecf", 1, "mass"],
  ["energy_intake_kcal", "Energy intake", "base-intake", 0, "energy"],
];
// a unit named by kind in the tables above, in the subject's units
const UNIT_OF = { mass: massUnit, energy: energyUnit };
const unitText = (kind) => (UNIT_OF[kind] ? UNIT_OF[kind]() : kind);

async function load(state) {
  const base = `/v1/subjects/${state.id}`;
  // the subject first: its preferred units name the figures of everything else
  const subject = await api(base);
  useUnits(subject.preferred_units);
  const [days, measurements, estimates, current] = await Promise.all([
    listAll(`${base}/days`, HISTORY_PAGE),
    listAll(`${base}/measurements`, HISTORY_PAGE),
    listAll(`${base}/estimates`, HISTORY_PAGE),
    api(`${base}/recommendation`).catch((error) => {
      if (error.status === 401 || error.status === 404) throw error;
      return { error };
    }),
  ]);
  // after the current one, so the list holds it
  const recommendations = await listAll(`${base}/recommendations`, HISTORY_PAGE);
  // the change since baseline and between the last two DXA results the estimates use
  const used = counted(measurements);
  const lastTwo = used.length >= 2 ? `?from=${used[used.length - 2].date}&to=${used[used.length - 1].date}` : "";
  const [sinceBaseline, betweenLast] = await Promise.all([
    api(`${base}/measurements/change`).then((c) => c.since_baseline, () => null),
    lastTwo ? api(`${base}/measurements/change${lastTwo}`).then((c) => c.between, () => null) : null,
  ]);
  state.dxaChange = { sinceBaseline, betweenLast };
  // the plan's reference up to the what-if panel's longest forecast (730 days) past the data
  const lastDate = estimates.length ? estimates[estimates.length - 1].date : subject.baseline.date;
  const points = await listAll(`${base}/reference?to=${addDays(lastDate, 731)}`, HISTORY_PAGE);
  Object.assign(state, { subject, days, measurements, estimates, recommendations });
  // δ of a day logged as kcal is computed in kg and kcal: read those days so when not in them
  const si = named("weight_kg") === "weight_kg" && named("physical_activity_kcal") === "physical_activity_kcal";
  const byPa = days.some((d) => fig(d, "physical_activity_kcal") !== null);
  const inSi = (path) => listAll(`${path}?units=kg,kcal`, HISTORY_PAGE);
  [state.siDays, state.siEstimates] = si || !byPa ? [days, estimates]
    : await Promise.all([inSi(`${base}/days`), inSi(`${base}/estimates`)]);
  state.current = current.error ? null : current;
  state.currentError = current.error ?? null;
  state.reference = planReference(subject, points);
}

const point = (date, y) => ({ x: dayNumber(date), y });

/** The plan's reference on each estimated morning from the plan's start. */
function referencePoints(state) {
  const ref = state.reference;
  if (!ref) return [];
  return state.estimates
    .map((e) => dayNumber(e.date))
    .filter((x) => x - ref.baselineDay >= ref.startDay)
    .map((x) => ({ x, y: ref.value(x - ref.baselineDay) }));
}

/** The latest version issued for each date, plus the current one. */
function issued(state) {
  const byDate = new Map();
  for (const rec of state.recommendations) byDate.set(rec.date, rec);
  if (state.current) byDate.set(state.current.date, state.current);
  return [...byDate.values()].sort((a, b) => a.date.localeCompare(b.date));
}

function boundLines(label, range, fromX, toX) {
  const extra = { borderDash: [2, 4], borderWidth: 1, pointHoverRadius: 0 };
  return [
    line(`${label} minimum`, [{ x: fromX, y: range.min }, { x: toX, y: range.min }], COLORS.bound, extra),
    line(`${label} maximum`, [{ x: fromX, y: range.max }, { x: toX, y: range.max }], COLORS.bound, extra),
  ];
}

function renderHeader(page, state) {
  const { subject } = state;
  const { plan } = subject;
  const title = subject.external_id ?? `Subject ${subject.id.slice(0, 8)}`;
  slot(page, "title").textContent = title;
  document.title = `${title} · bodycomp`;
  const b = plan.bounds;
  slot(page, "plan").textContent =
    `Plan version ${plan.version}: ${OUTPUT_LABEL[plan.output]} to ${num(fig(plan, "target_kg"), 1)} ${massUnit()} ` +
    `by ${plan.target_date} (${plan.controller}${plan.cadence === "weekly" ? ", weekly check-ins" : ""}); intake ${num(fig(b, "energy_intake_kcal").min, 0)}–` +
    `${num(fig(b, "energy_intake_kcal").max, 0)} ${energyUnit()}, δ ${num(b.activity_delta.min, 1)}–` +
    `${num(b.activity_delta.max, 1)}. Baseline ${subject.baseline.date}.`;
  const { lastLog, missingDays } = missingLogs(state.days, subject.baseline.date, todayIso());
  const stale = slot(page, "stale");
  stale.hidden = missingDays < STALE_LOG_DAYS;
  stale.dataset.missing = String(missingDays);
  stale.textContent = stale.hidden ? "" :
    `No log for ${plural(missingDays, "day")} (${lastLog ? `the last was ${lastLog}` : "none since the baseline"}): ` +
    "the estimates of those days rest on assumed inputs, not on logs.";
}

/** "estimated (equation)", "derived (equation)" or "measured" for one baseline figure. */
function sourceText(source, pal) {
  if (!source || source.source === "measured") return "measured";
  const name = EQUATION_TEXT[source.equation] ?? source.equation;
  const level = source.equation === "mifflin-st-jeor-1990-x-pal" && pal ? ` ${num(pal, 2)}` : "";
  return name ? `${source.source} (${name}${level})` : source.source;
}

function renderBaseline(page, state) {
  const { baseline } = state.subject;
  const sources = baseline.sources ?? {};
  fillDefinitions(slot(page, "baseline"), [
    ["Date", baseline.date],
    ["Weight", `${num(fig(baseline, "weight_kg"), 1)} ${massUnit()}, measured`],
    ...BASELINE_FIGURES.map(([key, label, id, digits, unit]) => {
      const source = sources[named(key)];
      const text = `${num(fig(baseline, key), digits)} ${unitText(unit)}, ${sourceText(source, baseline.physical_activity_level)}`;
      return [label, el("span", { "data-source": source?.source ?? "measured" }, text), id];
    }),
  ]);
}

/**
 * DXA results held back because they are far from what the estimator expected: each with its
 * reason and a button that confirms it (the estimates then use it, re-estimated from its date).
 */
function renderHeld(page, state) {
  const notice = slot(page, "held");
  const held = state.measurements.filter((m) => m.status === "held");
  notice.hidden = held.length === 0;
  notice.replaceChildren(...held.map((m) => {
    const button = el("button", { type: "button", "data-action": "confirm-dxa", "data-measurement": m.id }, "Confirm");
    button.addEventListener("click", () => confirmDxa(page, state, m, button));
    return el("p", { "data-held": m.id },
      `DXA of ${m.date} (fat ${num(fig(m, "fat_mass_kg"), 1)} ${massUnit()}) awaiting confirmation: ${m.status_reason ?? "held"}. `, button);
  }));
}

async function confirmDxa(page, state, measurement, button) {
  button.disabled = true;
  try {
    await api(`/v1/subjects/${state.id}/measurements/${measurement.id}/confirm`, { method: "POST" });
  } catch (error) {
    button.disabled = false;
    slot(page, "error").textContent = `Could not confirm the DXA result: ${error.message}`;
    return;
  }
  await refresh(page, state);
  announce(`Confirmed the DXA result of ${measurement.date}. Estimates updated from that date.`);
}

/** A page-level warning when the current recommendation was held back by a safety limit. */
function renderSafety(page, state) {
  const notice = slot(page, "safety");
  const hit = (state.current?.active_bounds ?? []).filter((name) => SAFETY_TEXT[name]);
  notice.hidden = hit.length === 0;
  notice.dataset.bounds = hit.join(" ");
  notice.textContent = hit.length
    ? `Safety limit: the recommendation for ${state.current.date} was held back (${hit.map((name) => SAFETY_TEXT[name]).join("; ")}).`
    : "";
}

function renderRecommendation(page, state) {
  const dl = slot(page, "recommendation");
  const rec = state.current;
  if (!rec) {
    fillDefinitions(dl, [["Unavailable", state.currentError?.message ?? "no recommendation"]]);
    return;
  }
  const bounds = state.subject.plan.bounds;
  // the bound in force may be tighter than the plan's: a day's change is capped as well
  const active = rec.active_bounds.length
    ? el("ul", { className: "plain" }, ...rec.active_bounds.map((name) => {
      if (SAFETY_TEXT[name]) {
        return el("li", { "data-bound": name }, el("span", { className: "badge badge-warn" }, "safety limit"), ` ${SAFETY_TEXT[name]}`);
      }
      const [what, side, key, end, digits, unit] = BOUND_TEXT[name] ?? [name, ""];
      // the value in force that day (the plan's bound narrowed by the daily-step rails)
      const value = rec.bounds && key ? ` at ${num(fig(rec.bounds, key)[end], digits)} ${unitText(unit)}`.trimEnd() : "";
      return el("li", { "data-bound": name }, `${what}: ${side} bound active${value}`);
    }))
    : "none";
  const planBounds = `intake ${num(fig(bounds, "energy_intake_kcal").min, 0)}–${num(fig(bounds, "energy_intake_kcal").max, 0)} ${energyUnit()}, ` +
    `δ ${num(bounds.activity_delta.min, 1)}–${num(bounds.activity_delta.max, 1)}`;
  fillDefinitions(dl, [
    ["For", rec.date, "rec-date"],
    ["Energy intake", `${num(fig(rec, "energy_intake_kcal"), 0)} ${energyUnit()}` + (fig(rec, "intake_bias_kcal") === null || fig(rec, "intake_bias_kcal") === undefined ? ""
      : ` as the subject will log it (the body needs ${num(fig(rec, "model_energy_intake_kcal"), 0)}; estimated bias ${num(fig(rec, "intake_bias_kcal"), 0)} ${energyUnit()} folded in)`), "rec-intake"],
    ["Activity δ", `${num(rec.activity_delta, 2)} kcal/kg/day (${num(fig(rec, "physical_activity_kcal"), 0)} ${energyUnit()})`, "rec-activity"],
    [`Plan output (${OUTPUT_LABEL[state.subject.plan.output]})`, `${num(fig(rec, "output_kg"), 2)} ${massUnit()}, reference ${num(fig(rec, "reference_kg"), 2)} ${massUnit()}`],
    ["Status", statusBadge(rec.status), "rec-status"],
    ["Why", reasonsOf(rec), "rec-reasons"],
    ["Active bounds", active, "rec-bounds"],
    ["Plan bounds", planBounds],
    ...(rec.check_in_date ? [["Weekly targets", `set at the check-in of ${rec.check_in_date}; they stand until the next one`, "rec-check-in"]] : []),
    ["Issued", `${rec.issued_at.replace("T", " ").slice(0, 16)} UTC, version ${rec.version ?? 1} (${rec.controller})`],
  ]);
}

/** The record's explanation (sentences the API makes from its reasons) and the reason codes. */
function reasonsOf(rec) {
  const reasons = rec.reasons ?? [];
  if (!reasons.length) return "not recorded for this version";
  return el("div", {},
    el("p", { className: "explanation" }, rec.explanation),
    el("ul", { className: "plain codes" }, ...reasons.map((r) => el("li", { "data-reason": r.code }, el("code", {}, r.code)))));
}

/** " (90%: low–high unit)", or nothing for a row stored before intervals existed. */
function interval(low, high, digits = 2, unit = massUnit()) {
  if (low === null || low === undefined || high === null || high === undefined) return "";
  return ` (90%: ${num(low, digits)}–${num(high, digits)} ${unit})`;
}

function renderEstimate(page, state) {
  const last = state.estimates[state.estimates.length - 1];
  const dl = slot(page, "estimate");
  if (!last) {
    fillDefinitions(dl, [["Estimate", "none yet"]]);
    return;
  }
  fillDefinitions(dl, [
    ["Morning of", last.date, "est-date"],
    ["Weight", `${num(fig(last, "weight_kg"), 2)} ${massUnit()}` + (fig(last, "measured_weight_kg") === null ? "" : ` (measured ${num(fig(last, "measured_weight_kg"), 2)} ${massUnit()})`), "est-weight"],
    ["Fat mass", `${num(fig(last, "fat_mass_kg"), 2)} ${massUnit()}` + interval(fig(last, "fat_mass_low_kg"), fig(last, "fat_mass_high_kg")), "est-fat"],
    ["Lean mass", `${num(fig(last, "lean_mass_kg"), 2)} ${massUnit()}` + interval(fig(last, "lean_mass_low_kg"), fig(last, "lean_mass_high_kg")), "est-lean"],
    ["Extracellular fluid", `${num(fig(last, "ecf_kg"), 2)} ${massUnit()}` + interval(fig(last, "ecf_low_kg"), fig(last, "ecf_high_kg")), "est-ecf"],
    ["Intake bias", fig(last, "intake_bias_kcal") === null || fig(last, "intake_bias_kcal") === undefined ? "not estimated yet"
      : `${num(fig(last, "intake_bias_kcal"), 0)} ${energyUnit()} eaten beyond the log` + interval(fig(last, "intake_bias_low_kcal"), fig(last, "intake_bias_high_kcal"), 0, energyUnit())
        + (last.adherence === null || last.adherence === undefined ? ""
          : `: the logs run about ${num(Math.abs(100 * (1 - last.adherence)), 0)}% ${last.adherence <= 1 ? "below" : "above"} what the weight implies`), "est-bias"],
    ["Adherence (14 days)", last.adherence === null || last.adherence === undefined ? "no days yet"
      : `${num(100 * last.adherence, 0)}% of the intake the weight implies was logged`, "est-adherence"],
    ["Latest DXA", (({ date, days }) => dxaText(date, days))(latestDxa(state.measurements, todayIso())), "est-dxa"],
    ["Inputs assumed", last.inputs_assumed ? "yes: some days' inputs were not logged" : "no"],
  ]);
}

const VERDICT_TEXT = { loss: "loss", gain: "gain", not_yet_detectable: "not yet detectable" };

/** "fat −1.50 kg (90%: −2.55 to −0.45 kg), loss" for one compartment's change, or null. */
function compartmentChange(label, c) {
  if (!c) return null;
  const signed = (v) => `${v > 0 ? "+" : ""}${num(v, 2)}`;
  const verdict = c.verdict === "not_yet_detectable"
    ? `not yet detectable (under the least significant change of ${num(fig(c, "least_significant_change_kg"), 2)} ${massUnit()})`
    : VERDICT_TEXT[c.verdict];
  return el("span", { "data-verdict": c.verdict },
    `${label} ${signed(fig(c, "change_kg"))} ${massUnit()} (90%: ${signed(fig(c, "low_kg"))} to ${signed(fig(c, "high_kg"))} ${massUnit()}), ${verdict}`);
}

/** Beside the DXA points: the change since baseline and between the last two DXA results. */
function renderDxaChange(page, state) {
  const rows = [
    ["Since baseline", state.dxaChange?.sinceBaseline, "chg-baseline"],
    ["Last two DXA", state.dxaChange?.betweenLast, "chg-last"],
  ].filter(([, change]) => change && (change.fat_mass || change.lean_mass));
  fillDefinitions(slot(page, "dxa-change"), rows.map(([term, change, id]) => {
    const parts = [compartmentChange("fat", change.fat_mass), compartmentChange("lean", change.lean_mass)].filter(Boolean);
    const text = el("span", {}, `${change.start.date} to ${change.end.date}: `);
    parts.forEach((part, i) => text.append(...(i ? ["; ", part] : [part])));
    return [term, text, id];
  }));
}

function chartOf(page, name, datasets, { yTitle, yOptions = {}, summary }) {
  const figure = page.querySelector(`[data-chart="${name}"]`);
  const chart = draw(figure.querySelector("canvas"), datasets, yTitle, yOptions);
  figure.querySelector(".chart-summary").textContent = summary;
  const details = figure.querySelector("details");
  const table = () => renderTable(slot(figure, "table"), chart);
  if (details.open) table();
  details.ontoggle = () => { if (details.open) table(); };
  return chart;
}

/** The first day number the charts show (``state.range``: 30, 90 or all days to the latest). */
function visibleFrom(state, lastX) {
  return state.range === "all" ? -Infinity : lastX - Number(state.range) + 1;
}

/** The band of an estimate field pair over the mornings that have it. */
function bandOf(label, estimates, lowKey, highKey, color) {
  const rows = estimates.filter((e) => fig(e, lowKey) !== null && fig(e, lowKey) !== undefined);
  if (!rows.length) return [];
  return band(label, rows.map((e) => point(e.date, fig(e, lowKey))), rows.map((e) => point(e.date, fig(e, highKey))), color);
}

function renderCharts(page, state) {
  const { subject } = state;
  const lastDay = Math.max(
    dayNumber(subject.baseline.date),
    ...[state.estimates, state.days, state.recommendations].map((rows) => (rows.length ? dayNumber(rows[rows.length - 1].date) : -Infinity)),
  );
  const from = visibleFrom(state, lastDay);
  const shown = (rows) => rows.filter((r) => dayNumber(r.date) >= from);
  const [estimates, days, measurements] = [state.estimates, state.days, counted(state.measurements)].map(shown);
  const output = subject.plan.output;
  const ref = referencePoints(state).filter((p) => p.x >= from);
  const refLine = line("Plan reference", ref, COLORS.reference, { borderDash: [6, 4] });
  const last = estimates[estimates.length - 1];
  const lastRef = ref[ref.length - 1];

  const weighed = days.filter((d) => fig(d, "weight_kg") !== null);
  const weightSets = [
    line("Estimated weight", estimates.map((e) => point(e.date, fig(e, "weight_kg"))), COLORS.estimated, { borderWidth: 1.5 }),
    ...bandOf("Weight", estimates, "weight_low_kg", "weight_high_kg", COLORS.estimated),
    dots("Measured weight", weighed.map((d) => point(d.date, fig(d, "weight_kg"))), COLORS.measured, { pointRadius: 3.5, backgroundColor: "rgba(17,24,39,0.35)", borderColor: COLORS.measured }),
  ];
  // the reference first, so it is drawn on top: its dashes stay visible on the estimate
  if (output === "body_mass") weightSets.unshift(refLine);
  const lastWeighed = weighed[weighed.length - 1];
  chartOf(page, "weight", weightSets, {
    yTitle: massUnit(),
    summary: (lastWeighed ? `Measured ${num(fig(lastWeighed, "weight_kg"), 2)} ${massUnit()} on ${lastWeighed.date}. ` : "") +
      (last ? `Estimated ${num(fig(last, "weight_kg"), 2)} ${massUnit()} on ${last.date}. ` : "") +
      (output === "body_mass" && lastRef ? `Reference ${num(lastRef.y, 2)} ${massUnit()}.` : ""),
  });

  const withLean = measurements.filter((m) => fig(m, "lean_mass_kg") !== null);
  const compSets = [
    line("Fat mass (estimated)", estimates.map((e) => point(e.date, fig(e, "fat_mass_kg"))), COLORS.fat),
    line("Lean mass (estimated)", estimates.map((e) => point(e.date, fig(e, "lean_mass_kg"))), COLORS.lean, { borderDash: [8, 3] }),
    line("ECF (estimated)", estimates.map((e) => point(e.date, fig(e, "ecf_kg"))), COLORS.ecf, { borderDash: [2, 2] }),
    ...bandOf("Fat", estimates, "fat_mass_low_kg", "fat_mass_high_kg", COLORS.fat),
    ...bandOf("Lean", estimates, "lean_mass_low_kg", "lean_mass_high_kg", COLORS.lean),
    ...bandOf("ECF", estimates, "ecf_low_kg", "ecf_high_kg", COLORS.ecf),
    dots("DXA fat mass", measurements.map((m) => point(m.date, fig(m, "fat_mass_kg"))), COLORS.fat, { pointStyle: "rectRot", pointRadius: 7, borderColor: "#111827", borderWidth: 2 }),
  ];
  if (withLean.length) {
    compSets.push(dots("DXA lean mass", withLean.map((m) => point(m.date, fig(m, "lean_mass_kg"))), COLORS.lean, { pointStyle: "rect", pointRadius: 6, borderColor: "#111827", borderWidth: 2 }));
  }
  if (output === "fat_mass") compSets.unshift(refLine);
  const lastDxa = measurements[measurements.length - 1];
  chartOf(page, "composition", compSets, {
    yTitle: massUnit(),
    summary: (last ? `Latest estimate (${last.date}): fat ${num(fig(last, "fat_mass_kg"), 2)} ${massUnit()}, lean ${num(fig(last, "lean_mass_kg"), 2)} ${massUnit()}, ECF ${num(fig(last, "ecf_kg"), 2)} ${massUnit()}. ` : "") +
      (lastDxa ? `${measurements.length} DXA result(s), the latest ${num(fig(lastDxa, "fat_mass_kg"), 2)} ${massUnit()} fat on ${lastDxa.date}.` : "No DXA result yet."),
  });

  const recs = issued(state).filter((r) => dayNumber(r.date) >= from);
  const firstX = Math.max(dayNumber(subject.baseline.date), from);
  const lastX = Math.max(last ? dayNumber(last.date) : firstX, ...recs.map((r) => dayNumber(r.date)));
  const bounds = subject.plan.bounds;
  const intakeLogged = days.filter((d) => fig(d, "energy_intake_kcal") !== null);
  const lastIntake = intakeLogged[intakeLogged.length - 1];
  const lastRec = recs[recs.length - 1];
  chartOf(page, "intake", [
    line("Logged intake", intakeLogged.map((d) => point(d.date, fig(d, "energy_intake_kcal"))), COLORS.logged),
    dots("Recommended intake", recs.map((r) => point(r.date, fig(r, "energy_intake_kcal"))), COLORS.recommended, { pointStyle: "triangle", pointRadius: 6 }),
    ...boundLines("Plan intake", fig(bounds, "energy_intake_kcal"), firstX, lastX),
  ], {
    yTitle: energyUnit(),
    summary: (lastIntake ? `Logged ${num(fig(lastIntake, "energy_intake_kcal"), 0)} ${units().energy} on ${lastIntake.date}. ` : "") +
      (lastRec ? `Recommended ${num(fig(lastRec, "energy_intake_kcal"), 0)} ${units().energy} for ${lastRec.date} (${recs.length} issued dates).` : ""),
  });

  // a day logged in kcal is shown as δ (kcal/kg/day) with that morning's weight, both read in
  // kg and kcal (state.siDays, state.siEstimates: the subject's own days when it uses them)
  const weightOn = new Map(state.siEstimates.map((e) => [e.date, e.measured_weight_kg ?? e.weight_kg]));  // in kg and kcal
  const activityLogged = state.siDays
    .map((d) => {
      if (d.activity_delta !== null) return point(d.date, d.activity_delta);
      if (d.physical_activity_kcal !== null && weightOn.has(d.date)) return point(d.date, d.physical_activity_kcal / weightOn.get(d.date));  // in kg and kcal
      return null;
    })
    .filter(Boolean);
  const lastActivity = activityLogged[activityLogged.length - 1];
  // the axis follows the data (and the plan's minimum), not the plan's maximum far above it
  const deltaBounds = bounds.activity_delta;
  const top = Math.max(deltaBounds.min, ...activityLogged.map((p) => p.y), ...recs.map((r) => r.activity_delta));
  const yMax = Math.min(deltaBounds.max, Math.ceil(top * 1.3 + 0.5));
  const offScale = deltaBounds.max > yMax ? ` The plan's maximum δ ${num(deltaBounds.max, 1)} is above the chart.` : "";
  chartOf(page, "activity", [
    line("Logged activity δ", activityLogged, COLORS.logged),
    dots("Recommended activity δ", recs.map((r) => point(r.date, r.activity_delta)), COLORS.recommended, { pointStyle: "triangle", pointRadius: 6 }),
    ...boundLines("Plan δ", deltaBounds, firstX, lastX).filter((d) => d.data[0].y <= yMax),
  ], {
    yTitle: "kcal/kg/day",
    yOptions: { min: 0, max: yMax },
    summary: (lastActivity ? `Logged δ ${num(lastActivity.y, 2)}. ` : "") +
      (lastRec ? `Recommended δ ${num(lastRec.activity_delta, 2)} for ${lastRec.date}.` : "") + offScale,
  });
}

/** The forms' fields and unit labels in the subject's units (the API takes either name); the
 * what-if schedule names its own rows (whatif.js). */
function renderUnits(page) {
  for (const input of page.querySelectorAll("input[data-si]")) input.name = named(input.dataset.si);
  for (const label of page.querySelectorAll("[data-unit]")) {
    label.textContent = label.dataset.unit === "mass" ? massUnit() : energyUnit();
  }
}

function render(page, state) {
  renderUnits(page);
  renderHeader(page, state);
  renderRecommendation(page, state);
  renderSafety(page, state);
  renderHeld(page, state);
  renderEstimate(page, state);
  renderBaseline(page, state);
  renderCharts(page, state);
  renderDxaChange(page, state);
  const dayDate = page.querySelector("#day-date");
  const today = todayIso();
  const next = state.current?.date ?? today;
  dayDate.value = next < today ? next : today;
}

function wireRange(page, state) {
  const range = page.querySelector("#chart-range");
  state.range = range.querySelector("input:checked").value;
  range.addEventListener("change", (event) => {
    state.range = event.target.value;
    renderCharts(page, state);
  });
}

/** Refuse a date not written YYYY-MM-DD at its field; true when it is one. */
function checkDate(input) {
  const error = isoDateError(input.value.trim());
  if (error) {
    setFieldError(input, error);
    input.focus();
    return false;
  }
  input.value = input.value.trim();
  return true;
}

function wireDayForm(page, state) {
  const form = page.querySelector("#day-form");
  const fields = () => ["weight_kg", "energy_intake_kcal", "activity_delta", "note"].map((f) => named(f));
  form.addEventListener("submit", async (event) => {
    event.preventDefault();
    clearErrors(form);
    const dateInput = form.elements.namedItem("date");
    if (!checkDate(dateInput)) return;
    await busy(form, async () => {
      let saved;
      try {
        saved = await api(`/v1/subjects/${state.id}/days/${dateInput.value}`, {
          method: "PUT",
          body: readFields(form, fields()),
        });
      } catch (error) {
        showProblem(form, error);
        return;
      }
      for (const name of fields()) form.elements.namedItem(name).value = "";
      await refresh(page, state);
      const est = saved.estimate;
      const rec = saved.recommendation;
      const message = `Saved ${saved.day.date}.` +
        (est ? ` Estimate for ${est.date}: ${num(fig(est, "weight_kg"), 2)} ${massUnit()}, fat ${num(fig(est, "fat_mass_kg"), 2)} ${massUnit()}.` : "") +
        (rec ? ` Next: ${num(fig(rec, "energy_intake_kcal"), 0)} ${energyUnit()}, δ ${num(rec.activity_delta, 2)} for ${rec.date}.` : "");
      form.querySelector(".form-ok").textContent = message;
      announce(message);
    });
  });
}

function wireDxaForm(page, state) {
  const form = page.querySelector("#dxa-form");
  form.elements.namedItem("date").value = todayIso();
  const fields = () => ["date", "fat_mass_kg", "lean_mass_kg"].map((f) => named(f));
  form.addEventListener("submit", async (event) => {
    event.preventDefault();
    clearErrors(form);
    if (!checkDate(form.elements.namedItem("date"))) return;
    await busy(form, async () => {
      let saved;
      try {
        saved = await api(`/v1/subjects/${state.id}/measurements`, {
          method: "POST",
          body: { method: "dxa", ...readFields(form, fields()) },
          headers: { "Idempotency-Key": idempotencyKey() },
        });
      } catch (error) {
        showProblem(form, error);
        return;
      }
      form.elements.namedItem(named("fat_mass_kg")).value = "";
      form.elements.namedItem(named("lean_mass_kg")).value = "";
      await refresh(page, state);
      const message = saved.status === "held"
        ? `Saved the DXA result of ${saved.date} and held it: ${saved.status_reason}. The estimates do not use it until you confirm it (above).`
        : `Saved the DXA result of ${saved.date}: fat ${num(fig(saved, "fat_mass_kg"), 2)} ${massUnit()}. Estimates updated from that date.`;
      form.querySelector(".form-ok").textContent = message;
      announce(message);
    });
  });
}

async function refresh(page, state) {
  const error = slot(page, "error");
  try {
    await load(state);
    error.textContent = "";
  } catch (err) {
    error.textContent = `Could not load the subject: ${err.message}`;
    throw err;
  }
  render(page, state);
  page.dataset.loadedAt = String(Date.now());
}

export async function showSubject(main, id) {
  main.replaceChildren(fromTemplate("tpl-subject"));
  const page = main.querySelector("#subject-page");
  const state = { id };
  wireRange(page, state);
  await refresh(page, state);
  wireDayForm(page, state);
  wireDxaForm(page, state);
  setupWhatIf(page, state);
}
