// The plan's reference trajectory (served by the API, computed by the core) and the
// per-subject summary for the list.
import { daysBetween, dayNumber } from "./format.js";
import { fig, massUnit } from "./units.js";

export const OUTPUT_LABEL = { body_mass: "body mass", fat_mass: "fat mass" };

/**
 * The reference from GET /reference points as a function of the day since the baseline (held
 * at the ends of the points), with the day the plan starts; null without points.
 */
export function planReference(subject, points) {
  if (!points.length) return null;
  const byDay = new Map(points.map((p) => [p.day, fig(p, "reference_kg")]));
  const first = points[0].day;
  const last = points[points.length - 1].day;
  return {
    value: (day) => byDay.get(Math.min(Math.max(day, first), last)),
    startDay: first,
    baselineDay: dayNumber(subject.baseline.date),
  };
}

/** Days before ``today`` without a log since the last one (or since the baseline). */
export function missingLogs(days, baselineDate, today) {
  const lastLog = days.length ? days[days.length - 1].date : null;
  return { lastLog, missingDays: Math.max(0, daysBetween(lastLog ?? baselineDate, today) - (lastLog ? 1 : 0)) };
}

/** The DXA results the estimates use: not a held one (awaiting confirmation) or a rejected one. */
export function counted(measurements) {
  return measurements.filter((m) => m.status !== "held" && m.status !== "rejected");
}

/** The latest DXA result's date and the days from it to ``today`` (null without one). */
export function latestDxa(measurements, today) {
  const used = counted(measurements);
  const last = used.length ? used[used.length - 1].date : null;
  return { date: last, days: last ? daysBetween(last, today) : null };
}

// What makes a subject need a clinician's look in a clinic day (the list sorts by it).
export const STALE_LOG_DAYS = 2;
// off plan: more than 1 kg from the reference (2.2 lb for a subject in pounds)
export const OFF_PLAN = { kg: 1.0, lb: 2.2 };
export const DXA_DUE_DAYS = 90;

/** The reasons a subject needs attention, most pressing first: ``[{key, text}]``. */
export function attention(summary) {
  const reasons = [];
  if (summary.missingDays >= STALE_LOG_DAYS) {
    reasons.push({ key: "stale", text: `no log for ${summary.missingDays} days` });
  }
  if (summary.status && summary.status !== "ok") {
    reasons.push({ key: "status", text: summary.status.replace("_", " ") });
  }
  const unit = massUnit(summary.units);
  if (summary.distance !== null && Math.abs(summary.distance) > OFF_PLAN[unit]) {
    reasons.push({ key: "off-plan", text: `off plan by ${Math.abs(summary.distance).toFixed(1)} ${unit}` });
  }
  if (summary.heldDxa > 0) {
    reasons.push({ key: "held", text: "DXA awaiting confirmation" });
  }
  if (summary.daysSinceDxa === null || summary.daysSinceDxa >= DXA_DUE_DAYS) {
    reasons.push({ key: "dxa", text: summary.daysSinceDxa === null ? "no DXA yet" : "DXA due" });
  }
  return reasons;
}

/**
 * The subject list's row: latest weigh-in, distance to plan, the latest DXA, status, the days
 * before ``today`` without a log, and the reasons it needs attention; figures in the subject's
 * preferred units (``units``), as the API answers them.
 */
export function summarize({ subject, recommendation, days, measurements, today }) {
  const units = subject.preferred_units;
  const weighed = days.filter((d) => fig(d, "weight_kg", units) !== null);
  const dxa = latestDxa(measurements, today);
  const summary = {
    units,
    latestWeight: weighed.length ? fig(weighed[weighed.length - 1], "weight_kg", units) : null,
    latestWeightDate: weighed.length ? weighed[weighed.length - 1].date : null,
    distance: recommendation
      ? fig(recommendation, "output_kg", units) - fig(recommendation, "reference_kg", units)
      : null,
    output: subject.plan.output,
    lastDxaDate: dxa.date,
    daysSinceDxa: dxa.days,
    heldDxa: measurements.filter((m) => m.status === "held").length,
    status: recommendation?.status ?? null,
    missingDays: missingLogs(days, subject.baseline.date, today).missingDays,
  };
  summary.attention = attention(summary);
  return summary;
}
