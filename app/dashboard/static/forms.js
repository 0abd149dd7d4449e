// Form reading and the API's field errors shown next to their fields.

/** A text field's value for the API: omitted when empty, a number when it reads as one,
 * else the raw text, so the API (the one validator) names the field in its answer. */
export function fieldValue(input) {
  const text = input.value.trim();
  if (text === "") return undefined;
  if (!/^[-+]?(\d+[.,]?\d*|[.,]\d+)(e[-+]?\d+)?$/i.test(text)) return text;
  const value = Number(text.replace(",", "."));
  return Number.isFinite(value) ? value : text;
}

/** The payload of the named inputs that have a value; numeric inputs give numbers. */
export function readFields(form, names) {
  const body = {};
  for (const name of names) {
    const input = form.elements.namedItem(name);
    const numeric = input.inputMode === "decimal" || input.inputMode === "numeric";
    const value = numeric ? fieldValue(input) : input.value.trim() || undefined;
    if (value !== undefined) body[name] = value;
  }
  return body;
}

function errorSlot(input) {
  const id = input.getAttribute("aria-describedby");
  const byId = id ? document.getElementById(id.split(" ")[0]) : null;
  return byId ?? input.parentElement.querySelector(".field-error");
}

export function clearErrors(form) {
  for (const input of form.querySelectorAll("[aria-invalid]")) input.removeAttribute("aria-invalid");
  for (const slot of form.querySelectorAll(".field-error, .form-error, .form-ok")) slot.textContent = "";
}

export function setFieldError(input, message) {
  input.setAttribute("aria-invalid", "true");
  const slot = errorSlot(input);
  slot.textContent = slot.textContent ? `${slot.textContent} ${message}` : message;
}

/** The input an error's ``loc`` names: ``["body", "schedule", 0, "from_day"]`` ->
 * ``[data-loc~="schedule.0.from_day"]`` or ``[name="schedule.0.from_day"]``. */
function inputFor(form, loc) {
  const key = loc.slice(1).join(".");
  for (const input of form.querySelectorAll("input, select, textarea")) {
    const locs = (input.dataset.loc ?? input.name).split(" ");
    if (locs.includes(key)) return input;
  }
  return null;
}

/** Show an ApiError on ``form``: each field error next to its field, the rest on top. */
export function showProblem(form, error) {
  clearErrors(form);
  const problem = error.problem ?? {};
  let errors = problem.errors ?? [];
  if (!errors.length && problem.field) errors = [{ loc: ["body", problem.field], msg: problem.detail }];
  if (!errors.length && error.status === 409 && form.dataset.conflict) {
    errors = [{ loc: ["body", form.dataset.conflict], msg: problem.detail ?? error.message }];
  }
  const unplaced = [];
  let first = null;
  for (const item of errors) {
    const input = inputFor(form, item.loc);
    if (input) {
      setFieldError(input, item.msg);
      first ??= input;
    } else {
      unplaced.push(`${item.loc.slice(1).join(".") || item.loc.join(".")}: ${item.msg}`);
    }
  }
  const summary = form.querySelector(".form-error");
  if (unplaced.length) summary.textContent = unplaced.join(" · ");
  else if (!errors.length) summary.textContent = error.message;
  first?.focus();
}

/** Disable the submit button while ``work`` runs. */
export async function busy(form, work) {
  const button = form.querySelector('button[type="submit"]');
  button.disabled = true;
  form.setAttribute("aria-busy", "true");
  try {
    return await work();
  } finally {
    button.disabled = false;
    form.removeAttribute("aria-busy");
  }
}
