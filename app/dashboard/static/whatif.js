// What if: forecast from the latest estimate under the plan or under a typed schedule, on the
// paper's model and, when asked, on Hall's adult model beside it.
import { api } from "./api.js";
import { COLORS, draw, line, renderTable } from "./charts.js";
import { announce, fromTemplate, slot } from "./dom.js";
import { dayNumber, num, signed } from "./format.js";
import { busy, clearErrors, fieldValue, setFieldError, showProblem } from "./forms.js";
import { energyUnit, fig, massUnit, named } from "./units.js";

const PERIOD_FIELDS = [
  ["from_day", "from day"],
  ["energy_intake_kcal", () => `intake (${energyUnit()})`],
  ["activity_delta", "activity δ"],
];

function renumber(tbody) {
  [...tbody.rows].forEach((row, index) => {
    for (const [name, label] of PERIOD_FIELDS) {
      const input = row.querySelector(`[data-field="${name}"]`);
      const error = input.nextElementSibling;
      input.name = `schedule.${index}.${named(name)}`;
      input.id = `fc-${index}-${name}`;
      error.id = `fc-${index}-${name}-error`;
      input.setAttribute("aria-label", `Period ${index + 1}: ${typeof label === "function" ? label() : label}`);
      input.setAttribute("aria-describedby", error.id);
    }
    row.querySelector('[data-action="remove-period"]').setAttribute("aria-label", `Remove period ${index + 1}`);
  });
}

function addPeriod(tbody, values) {
  const fragment = fromTemplate("tpl-period");
  const row = fragment.querySelector("tr");
  for (const [name] of PERIOD_FIELDS) {
    const input = row.querySelector(`[name="${name}"]`);
    input.dataset.field = name;
    input.value = values[name] ?? "";
  }
  tbody.append(row);
  renumber(tbody);
  return row;
}

function summarize(result, state, hall) {
  const n = result.day.length - 1;
  const at = (series, i) => series[i];
  const parts = [
    `After ${n} days (${result.date[n]}):`,
    `weight ${num(at(fig(result, "weight_kg"), n), 1)} ${massUnit()} (${signed(fig(result, "weight_kg")[n] - fig(result, "weight_kg")[0], 1)}),`,
    `fat ${num(fig(result, "fat_mass_kg")[n], 1)} ${massUnit()} (${signed(fig(result, "fat_mass_kg")[n] - fig(result, "fat_mass_kg")[0], 1)}),`,
    `lean ${num(fig(result, "lean_mass_kg")[n], 1)} ${massUnit()}, ECF ${num(fig(result, "ecf_kg")[n], 1)} ${massUnit()}.`,
  ];
  const ref = state.reference;
  if (ref) parts.push(`The plan's reference then: ${num(ref.value(dayNumber(result.date[n]) - ref.baselineDay), 1)} ${massUnit()}.`);
  if (fig(result, "energy_intake_kcal")?.length) {
    const mean = (xs) => xs.reduce((a, b) => a + b, 0) / xs.length;
    parts.push(`Following the plan: mean intake ${num(mean(fig(result, "energy_intake_kcal")), 0)} ${energyUnit()}, mean δ ${num(mean(result.activity_delta), 2)}.`);
  }
  if (hall) {
    const paperEnd = fig(result, "weight_kg")[n];
    const hallEnd = fig(hall, "weight_kg")[fig(hall, "weight_kg").length - 1];
    parts.push(`End weight: ${num(paperEnd, 1)} ${massUnit()} on the paper's model, ${num(hallEnd, 1)} ${massUnit()} on Hall's adult model (Hall − paper: ${signed(hallEnd - paperEnd, 2)} ${massUnit()}).`);
  }
  return parts.join(" ");
}

function chartIn(section, name, datasets) {
  const figure = section.querySelector(`[data-chart="${name}"]`);
  const chart = draw(figure.querySelector("canvas"), datasets, massUnit());
  const details = figure.querySelector("details");
  const table = () => renderTable(slot(figure, "table"), chart);
  if (details.open) table();
  details.ontoggle = () => { if (details.open) table(); };
}

/** Draw the paper's forecast ``result`` and, when given, Hall's ``hall`` beside it. */
function drawForecast(section, result, state, hall = null) {
  const xs = result.date.map(dayNumber);
  const series = (values) => values.map((y, i) => ({ x: xs[i], y }));
  const hallSeries = (values) => values.map((y, i) => ({ x: dayNumber(hall.date[i]), y }));
  const which = hall ? "paper's model" : "forecast";
  const ref = state.reference;
  const refLine = ref
    ? line("Plan reference", xs.map((x) => ({ x, y: ref.value(x - ref.baselineDay) })), COLORS.reference, { borderDash: [6, 4] })
    : null;
  const onWeight = state.subject.plan.output === "body_mass";
  const hallLine = (label, values) =>
    line(label, hallSeries(values), COLORS.hall, { borderWidth: 2.5, borderDash: [10, 4], pointStyle: "triangle" });
  chartIn(section, "forecast", [
    ...(refLine && onWeight ? [refLine] : []),
    line(`Weight (${which})`, series(fig(result, "weight_kg")), COLORS.estimated, { borderWidth: 2.5 }),
    ...(hall ? [hallLine("Weight (Hall's model)", fig(hall, "weight_kg"))] : []),
  ]);
  chartIn(section, "forecast-composition", [
    ...(refLine && !onWeight ? [refLine] : []),
    line(`Fat mass (${which})`, series(fig(result, "fat_mass_kg")), COLORS.fat),
    ...(hall ? [hallLine("Fat mass (Hall's model)", fig(hall, "fat_mass_kg"))] : []),
    line(`Lean mass (${which})`, series(fig(result, "lean_mass_kg")), COLORS.lean, { borderDash: [8, 3] }),
    line(`ECF (${which})`, series(fig(result, "ecf_kg")), COLORS.ecf, { borderDash: [2, 2] }),
  ]);
  const how = result.mode === "plan" ? "following the plan's recommendations" : "under the schedule";
  section.querySelector("#cap-forecast").textContent = `Forecast ${how}: body weight`;
  section.querySelector("#cap-forecast-composition").textContent = `Forecast ${how}: fat, lean and extracellular fluid`;
  const text = summarize(result, state, hall);
  section.querySelector("#sum-forecast").textContent = text;
  section.dataset.forecastMode = result.mode;
  section.dataset.forecastModels = hall ? "paper hall" : "paper";
  announce(text);
}

export function setupWhatIf(page, state) {
  const section = page.querySelector("#whatif");
  const form = section.querySelector("#forecast-form");
  const schedule = section.querySelector("#fc-schedule");
  const tbody = schedule.querySelector("tbody");
  const rec = state.current;
  addPeriod(tbody, {
    from_day: "0",
    energy_intake_kcal: rec ? String(Math.round(fig(rec, "energy_intake_kcal"))) : "",
    activity_delta: rec ? String(Math.round(rec.activity_delta * 10) / 10) : "",
  });
  const mode = () => form.elements.namedItem("mode").value;
  const syncMode = () => { schedule.disabled = mode() !== "schedule"; };
  form.addEventListener("change", syncMode);
  syncMode();
  section.addEventListener("click", (event) => {
    const action = event.target.closest("[data-action]")?.dataset.action;
    if (action === "add-period") {
      const lastRow = tbody.rows[tbody.rows.length - 1];
      const from = lastRow ? fieldValue(lastRow.querySelector('[data-field="from_day"]')) : undefined;
      const row = addPeriod(tbody, { from_day: typeof from === "number" ? String(from + 30) : "" });
      row.querySelector("input").focus();
    } else if (action === "remove-period") {
      const row = event.target.closest("tr");
      const focusTarget = row.previousElementSibling?.querySelector("input") ?? section.querySelector('[data-action="add-period"]');
      row.remove();
      renumber(tbody);
      focusTarget.focus();
    }
  });
  // unticking the box takes its refusal away with it
  form.elements.namedItem("compare_hall").addEventListener("change", (event) => {
    if (event.target.checked) return;
    event.target.removeAttribute("aria-invalid");
    form.querySelector("#fc-compare-hall-error").textContent = "";
  });
  form.addEventListener("submit", async (event) => {
    event.preventDefault();
    clearErrors(form);
    const body = {};
    const days = fieldValue(form.elements.namedItem("days"));
    if (days !== undefined) body.days = days;
    if (mode() === "schedule") {
      body.schedule = [...tbody.rows].map((row) => {
        const period = {};
        for (const [name] of PERIOD_FIELDS) {
          const value = fieldValue(row.querySelector(`[data-field="${name}"]`));
          if (value !== undefined) period[named(name)] = value;
        }
        return period;
      });
    }
    const compare = form.elements.namedItem("compare_hall");
    const post = (model) => api(`/v1/subjects/${state.id}/forecast`, { method: "POST", body: { ...body, model } });
    await busy(form, async () => {
      const [paper, hall] = await Promise.allSettled([
        post("paper"),
        compare.checked ? post("hall") : Promise.resolve(null),
      ]);
      if (paper.status === "rejected") {
        showProblem(form, paper.reason);
        return;
      }
      if (hall.status === "rejected") {
        // e.g. 422: the subject lacks sex, birth date or height; the paper's forecast still shows
        const problem = hall.reason.problem ?? {};
        setFieldError(compare, problem.errors?.[0]?.msg ?? hall.reason.message);
      }
      drawForecast(section, paper.value, state, hall.status === "fulfilled" ? hall.value : null);
    });
  });
}
