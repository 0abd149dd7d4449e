// Calendar days and numbers. A day is an ISO date string; charts use its day number
// (days since 1970-01-01), so the x axis is linear and needs no date adapter.
const MS_PER_DAY = 86_400_000;

export function dayNumber(iso) {
  const [y, m, d] = iso.slice(0, 10).split("-").map(Number);
  return Math.round(Date.UTC(y, m - 1, d) / MS_PER_DAY);
}

export function isoOf(day) {
  return new Date(day * MS_PER_DAY).toISOString().slice(0, 10);
}

export function addDays(iso, days) {
  return isoOf(dayNumber(iso) + days);
}

/** Days from ``a`` to ``b`` (both ISO dates). */
export function daysBetween(a, b) {
  return dayNumber(b) - dayNumber(a);
}

/** Why ``text`` is not a calendar date written YYYY-MM-DD, or "" when it is one. */
export function isoDateError(text) {
  if (!/^\d{4}-\d{2}-\d{2}$/.test(text)) return "Write the date as YYYY-MM-DD, e.g. 2026-03-14.";
  return isoOf(dayNumber(text)) === text ? "" : `${text} is not a date in the calendar.`;
}

/** Today in the browser's calendar. */
export function todayIso() {
  const now = new Date();
  const mm = String(now.getMonth() + 1).padStart(2, "0");
  const dd = String(now.getDate()).padStart(2, "0");
  return `${now.getFullYear()}-${mm}-${dd}`;
}

const DASH = "—";

export function num(value, digits = 1) {
  if (value === null || value === undefined || Number.isNaN(value)) return DASH;
  return value.toLocaleString("en", {
    minimumFractionDigits: digits,
    maximumFractionDigits: digits,
  });
}

export function signed(value, digits = 1) {
  if (value === null || value === undefined || Number.isNaN(value)) return DASH;
  const text = num(Math.abs(value), digits);
  if (Number(text) === 0) return text;
  return value > 0 ? `+${text}` : `−${text}`;
}

export function plural(count, word) {
  return `${count} ${word}${count === 1 ? "" : "s"}`;
}

/** The latest DXA as the list and the subject page both say it: "30 days ago (2026-11-23)". */
export function dxaText(date, days) {
  if (date === null) return "never";
  return `${days === 0 ? "today" : `${plural(days, "day")} ago`} (${date})`;
}
