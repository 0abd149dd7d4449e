// The plan's reference trajectory (served by the API, computed by the core) and the
// per-subject summary for the list.
import { daysBetween, dayNumber } from "./format.js";

export const OUTPUT_LABEL = { body_mass: "body mass", fat_mass: "fat mass" };

/**
 * The reference from GET /reference points as a function of the day since the baseline (held
 * at the ends of the points), with the day the plan starts; null without points.
 */
export function planReference(subject, points) {
  if (!points.length) return null;
  const byDay = new Map(points.map((p) => [p.day, p.reference_kg]));
  const first = points[0].day;
  const last = points[points.length - 1].day;
  return {
    value: (day) => byDay.get(Math.min(Math.max(day, first), last)),
    startDay: first,
    baselineDay: dayNumber(subject.baseline.date),
  };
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
