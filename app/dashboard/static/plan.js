// The plan's reference trajectory and the per-subject summary for the list.
// The reference mirrors app/core/trajectory.py (CubicReference) and
// app/services/estimation.py (plan_spec); the e2e test checks it against the reference_kg of
// every recommendation the API issued.
import { dayNumber, daysBetween } from "./format.js";

/** y(t) = y0 + s0 t + c2 t² + c3 t³ on [0, H] from ``startDay``, y1 after H. */
export function cubicReference({ y0, s0, y1, s1 = 0, horizon, startDay = 0 }) {
  const H = horizon;
  const dy = y1 - y0;
  const c2 = (3 * dy - (2 * s0 + s1) * H) / H ** 2;
  const c3 = (-2 * dy + (s0 + s1) * H) / H ** 3;
  return (day) => {
    const t = day - startDay;
    if (t <= 0) return t < 0 ? y0 + s0 * t : y0;
    if (t >= H) return y1;
    return y0 + s0 * t + c2 * t * t + c3 * t ** 3;
  };
}

/** The controlled output each morning: the measured weight (else the estimate), or fat. */
export function outputOf(output, estimate) {
  if (output === "body_mass") return estimate.measured_weight_kg ?? estimate.weight_kg;
  return estimate.fat_mass_kg;
}

export const OUTPUT_LABEL = { body_mass: "body mass", fat_mass: "fat mass" };

/**
 * The current plan version's reference as a function of the day since the baseline, with the
 * day it starts; null before there is an estimate.
 */
export function planReference(subject, estimates) {
  if (!estimates.length) return null;
  const { plan, baseline } = subject;
  const startDate = plan.version === 1 ? baseline.date : plan.created_at.slice(0, 10);
  const dayOf = (iso) => daysBetween(baseline.date, iso);
  const firstDay = dayOf(estimates[0].date);
  const lastDay = dayOf(estimates[estimates.length - 1].date);
  const startDay = Math.max(0, Math.min(dayOf(startDate), lastDay));
  const atStart = estimates[startDay - firstDay] ?? estimates[0];
  const y0 = outputOf(plan.output, startDay >= firstDay ? atStart : estimates[0]);
  const horizon = Math.max(1, dayOf(plan.target_date) - startDay);
  const value = cubicReference({
    y0,
    s0: plan.initial_slope_kg_per_day,
    y1: plan.target_kg,
    horizon,
    startDay,
  });
  return { value, startDay, baselineDay: dayNumber(baseline.date) };
}

/**
 * The subject list's row: latest weigh-in, distance to plan, days since DXA, status, and the
 * days before ``today`` without a log.
 */
export function summarize({ subject, recommendation, days, measurements, today }) {
  const weighed = days.filter((d) => d.weight_kg !== null);
  const latestWeight = weighed.length ? weighed[weighed.length - 1] : null;
  const lastLog = days.length ? days[days.length - 1].date : null;
  const since = lastLog ?? subject.baseline.date;
  const missingDays = Math.max(0, daysBetween(since, today) - (lastLog ? 1 : 0));
  const lastDxa = measurements.length ? measurements[measurements.length - 1].date : null;
  return {
    latestWeight,
    distanceKg: recommendation ? recommendation.output_kg - recommendation.reference_kg : null,
    output: subject.plan.output,
    daysSinceDxa: lastDxa ? daysBetween(lastDxa, today) : null,
    status: recommendation?.status ?? null,
    missingDays,
  };
}
