// The units a subject's figures are shown in: its preferred_units. The API answers in them
// (a figure is named with its unit: weight_lb for weight_kg, energy_intake_kj for
// energy_intake_kcal), so the dashboard converts nothing: it reads each figure by its name in
// the subject's units and labels it with that unit.
const SUFFIX = { kg: "_kg", lb: "_lb", kcal: "_kcal", kJ: "_kj" };
const SI = { mass: "kg", energy: "kcal" };

let shown = { ...SI };

/** Show figures in ``preferred`` (a subject's ``preferred_units``) from now on. */
export function useUnits(preferred) {
  shown = { mass: preferred?.mass ?? SI.mass, energy: preferred?.energy ?? SI.energy };
}

/** The units in use: ``{mass, energy}``. */
export function units() {
  return { ...shown };
}

/** The name of the SI field ``si`` (``weight_kg``) in ``using`` (``weight_lb``). */
export function named(si, using = shown) {
  return si
    .replace(/_kg(_per_day)?$/, (_, rate) => SUFFIX[using.mass] + (rate ?? ""))
    .replace(/_kcal$/, SUFFIX[using.energy]);
}

/** The figure ``si`` of ``obj`` as the API sent it in ``using`` (undefined when absent). */
export function fig(obj, si, using = shown) {
  return obj === null || obj === undefined ? undefined : obj[named(si, using)];
}

/** The mass unit (kg or lb). */
export function massUnit(using = shown) {
  return using.mass;
}

/** The energy unit per day (kcal/day or kJ/day). */
export function energyUnit(using = shown) {
  return `${using.energy}/day`;
}
