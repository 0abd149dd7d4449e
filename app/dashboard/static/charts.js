// Chart.js (vendor/chart.umd.js, loaded before the modules) with a linear day axis.
import { isoOf, num } from "./format.js";

// Each colour keeps at least 4.5:1 against white; dashes and point shapes tell series
// apart without colour.
export const COLORS = {
  measured: "#111827",
  estimated: "#1d4ed8",
  reference: "#b45309",
  fat: "#b91c1c",
  lean: "#15803d",
  ecf: "#7e22ce",
  logged: "#1d4ed8",
  recommended: "#b45309",
  bound: "#4b5563",
  hall: "#0e7490",
};

function ChartJs() {
  if (!window.Chart) throw new Error("Chart.js did not load (static/vendor/chart.umd.js).");
  return window.Chart;
}

export function configureDefaults() {
  const Chart = ChartJs();
  Chart.defaults.font.family = getComputedStyle(document.body).fontFamily;
  Chart.defaults.font.size = 13;
  Chart.defaults.color = "#1f2937";
  Chart.defaults.borderColor = "#d1d5db";
}

/** A line dataset of ``{x: day number, y}`` points. */
export function line(label, points, color, extra = {}) {
  return {
    label,
    data: points,
    borderColor: color,
    backgroundColor: color,
    borderWidth: 2,
    pointRadius: 0,
    pointHoverRadius: 4,
    tension: 0,
    ...extra,
  };
}

/** A 90% band: its lower and upper edges as two thin lines, the area between them shaded. */
export function band(label, low, high, color) {
  const edge = { borderWidth: 0.5, borderColor: color, pointRadius: 0, pointHoverRadius: 0 };
  return [
    line(`${label} 90% interval, low`, low, color, { ...edge, backgroundColor: "rgba(0,0,0,0)", bandEdge: true }),
    line(`${label} 90% interval, high`, high, color, { ...edge, fill: "-1", backgroundColor: `${color}22` }),
  ];
}

/** Points only (measurements, issued recommendations). */
export function dots(label, points, color, extra = {}) {
  return line(label, points, color, { showLine: false, pointRadius: 3, borderWidth: 1, ...extra });
}

/** Legend entries drawn as their series are: a line (with its dashes) for a line, the point's
 * shape, fill and border for points. */
function legendItems(chart) {
  const items = ChartJs().defaults.plugins.legend.labels.generateLabels(chart);
  for (const item of items) {
    const dataset = chart.data.datasets[item.datasetIndex];
    if (dataset.showLine === false) {
      item.pointStyle = dataset.pointStyle ?? "circle";
      item.fillStyle = dataset.backgroundColor;
      item.lineDash = [];
    } else {
      item.pointStyle = "line";
      item.lineWidth = Math.max(2, dataset.borderWidth ?? 2);
    }
  }
  return items;
}

function options(yTitle, yOptions) {
  return {
    animation: false,
    responsive: true,
    maintainAspectRatio: false,
    parsing: false,
    normalized: true,
    interaction: { mode: "nearest", axis: "x", intersect: false },
    scales: {
      x: {
        type: "linear",
        ticks: {
          precision: 0,
          maxRotation: 0,
          autoSkipPadding: 24,
          callback: (value) => (Number.isInteger(value) ? isoOf(value) : ""),
        },
      },
      y: { grace: "4%", title: { display: true, text: yTitle }, ...yOptions },
    },
    plugins: {
      legend: {
        position: "bottom",
        // a band's lower edge is not listed: its upper edge stands for the shaded band
        labels: {
          usePointStyle: true, pointStyleWidth: 26, boxHeight: 8, generateLabels: legendItems,
          filter: (item, data) => !data.datasets[item.datasetIndex].bandEdge,
        },
      },
      tooltip: {
        callbacks: {
          title: (items) => (items.length ? isoOf(items[0].parsed.x) : ""),
          label: (item) => `${item.dataset.label}: ${num(item.parsed.y, 2)}`,
        },
      },
    },
  };
}

/** Draw (or redraw in place) the chart on ``canvas``; returns the Chart instance. */
export function draw(canvas, datasets, yTitle, yOptions = {}) {
  const Chart = ChartJs();
  const existing = Chart.getChart(canvas);
  if (existing) {
    existing.data.datasets = datasets;
    Object.assign(existing.options.scales.y, yOptions);
    existing.update();
    return existing;
  }
  return new Chart(canvas, { type: "line", data: { datasets }, options: options(yTitle, yOptions) });
}

/** The chart's data as a table (the keyboard and screen-reader view of a canvas). */
export function renderTable(container, chart, digits = 2) {
  const datasets = chart.data.datasets;
  const days = [...new Set(datasets.flatMap((d) => d.data.map((p) => p.x)))].sort((a, b) => a - b);
  const table = document.createElement("table");
  const head = table.createTHead().insertRow();
  for (const title of ["Date", ...datasets.map((d) => d.label)]) {
    const th = document.createElement("th");
    th.scope = "col";
    th.textContent = title;
    head.append(th);
  }
  const lookup = datasets.map((d) => new Map(d.data.map((p) => [p.x, p.y])));
  const body = table.createTBody();
  for (const day of days) {
    const row = body.insertRow();
    const th = document.createElement("th");
    th.scope = "row";
    th.textContent = isoOf(day);
    row.append(th);
    for (const values of lookup) row.insertCell().textContent = values.has(day) ? num(values.get(day), digits) : "";
  }
  container.replaceChildren(table);
}
