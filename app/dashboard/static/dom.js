// Small DOM helpers; text always goes in through textContent, never as markup.

export function fromTemplate(id) {
  return document.getElementById(id).content.cloneNode(true);
}

export function slot(root, name) {
  return root.querySelector(`[data-slot="${name}"]`);
}

/** ``el("span", {className: "badge"}, "ok")``: properties, then children (text or nodes). */
export function el(tag, props = {}, ...children) {
  const node = document.createElement(tag);
  for (const [key, value] of Object.entries(props)) {
    if (key.startsWith("data-") || key.startsWith("aria-")) node.setAttribute(key, value);
    else node[key] = value;
  }
  node.append(...children.filter((c) => c !== null && c !== undefined));
  return node;
}

/** Fill a <dl> from ``[term, description, id?]`` rows; a description may be a node. */
export function fillDefinitions(dl, rows) {
  dl.replaceChildren();
  for (const [term, description, id] of rows) {
    const dd = el("dd", id ? { id } : {}, description);
    dl.append(el("dt", {}, term), dd);
  }
}

const STATUS_TEXT = { ok: "ok", saturated: "saturated", insufficient_data: "insufficient data",
  stale: "stale: nothing logged lately" };

export function statusBadge(status) {
  const kind = status === "ok" ? "ok" : "warn";
  return el("span", { className: `badge badge-${kind}`, "data-status": status }, STATUS_TEXT[status] ?? status);
}

/** Tell screen readers what just happened (the polite live region). */
export function announce(text) {
  const region = document.getElementById("announcer");
  region.textContent = "";
  window.setTimeout(() => {
    region.textContent = text;
  }, 30);
}
